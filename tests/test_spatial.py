"""epitool.spatial: Moran, LISA and correlogram against esda, NumPy twins and exact nulls.

Every graph is a real contact graph of a Voronoi label image (epitool.synthetic).
"""

from pathlib import Path

import esda  # test dependency (pyproject [test]); the peer every number is checked against
import numpy as np
import pandas as pd
import pytest
from scipy import ndimage, stats

from epitool import EpitoolWarning, InputError, contacts, correlogram, lisa, moran, to_weights
from epitool import spatial
from epitool.synthetic import voronoi_tissue

from epitool._reference import spatial as naive


def _tissue(shape=(240, 240), n=150, seed=3, smooth=15.0, noise=0.2, gap=0, periodic=False):
    lab = voronoi_tissue(shape, n, seed=seed, gap=gap, periodic=periodic)
    ct = contacts(lab, gap=2 if gap else 0, periodic=periodic)
    labels = np.unique(lab[lab > 0])
    rng = np.random.default_rng(seed)
    field = ndimage.gaussian_filter(rng.normal(size=lab.shape), smooth, mode="wrap")
    x = ndimage.mean(field, lab, labels) / field.std() + noise * rng.normal(size=len(labels))
    return lab, ct, pd.Series(x, index=labels)


def _dense(ct, labels):
    return naive.dense_weights(labels, ct.focal, ct.neighbor)


# ---------------------------------------------------------------------------- analytic
@pytest.mark.parametrize("gap,periodic", [(0, False), (2, False), (0, True)])
def test_analytic_statistics_match_esda(gap, periodic):
    _, ct, vals = _tissue(gap=gap, periodic=periodic)
    w = to_weights(ct, ids=vals.index, transform="r")
    y = vals.to_numpy()
    mi = esda.Moran(y, w, permutations=0)
    m = moran(vals, ct, permutations=0).iloc[0]
    for ours, theirs in [("I", "I"), ("EI", "EI"), ("VI_norm", "VI_norm"),
                         ("VI_rand", "VI_rand"), ("z_norm", "z_norm"), ("z_rand", "z_rand"),
                         ("p_norm", "p_norm"), ("p_rand", "p_rand")]:
        np.testing.assert_allclose(m[ours], getattr(mi, theirs), rtol=1e-10, atol=1e-14,
                                   err_msg=ours)
    ml = esda.Moran_Local(y, w, permutations=0)
    n = len(y)
    c = (n - 1) / n   # esda's moments are those of the n-scaled I_i = Is / c (module notes)
    for moments, (e, v) in {"total": (ml.EI, ml.VI), "conditional": (ml.EIc, ml.VIc)}.items():
        lo = lisa(vals, ct, permutations=0, moments=moments)
        np.testing.assert_allclose(lo.Ii, ml.Is, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(lo.EIi, c * e, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(lo.VIi, c * c * v, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(lo.ZIi, (ml.Is / c - e) / np.sqrt(v), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(lo.p_norm, 2 * stats.norm.sf(np.abs(lo.ZIi)), rtol=1e-10)
    pd.testing.assert_frame_equal(lisa(vals, ct, permutations=0), lo)   # the default
    # esda quadrants: 1 HH, 2 LH, 3 LL, 4 HL
    assert (lo.quadrant.map({"HH": 1, "LH": 2, "LL": 3, "HL": 4}).to_numpy() == ml.q).all()
    # spdep's default mlvar=TRUE divides by n instead of n - 1 (docs/spatial.md)
    n = len(y)
    z = y - y.mean()
    spdep_ii = z / (z @ z / n) * (_dense(ct, vals.index) @ z / _dense(ct, vals.index).sum(1))
    np.testing.assert_allclose(spdep_ii, lo.Ii * n / (n - 1), rtol=1e-10, atol=1e-12)


def test_analytic_statistics_match_numpy_twin():
    _, ct, vals = _tissue(n=80, seed=7)
    a = _dense(ct, vals.index)
    w = naive.row_standardise(a)
    g = naive.naive_global_moran(vals.to_numpy(), w)
    m = moran(vals, ct, permutations=0).iloc[0]
    for key in g:
        np.testing.assert_allclose(m[key], g[key], rtol=1e-10)
    loc = naive.naive_local_moran(vals.to_numpy(), w)   # total randomisation, esda's scale
    lo = lisa(vals, ct, permutations=0, moments="total")
    c = (len(vals) - 1) / len(vals)
    np.testing.assert_allclose(lo.Ii, loc["Ii"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(lo.EIi, c * loc["EIi"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(lo.VIi, c * c * loc["VIi"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(lo.ZIi, (loc["Ii"] / c - loc["EIi"]) / np.sqrt(loc["VIi"]),
                               rtol=1e-10, atol=1e-12)


def _edge_table(edges):
    a = [i for i, j in edges] + [j for i, j in edges]
    b = [j for i, j in edges] + [i for i, j in edges]
    return pd.DataFrame({"frame": 0, "focal": a, "neighbor": b, "length": 1.0})


def _enumerated_moments(z, adj):
    """Mean and variance of I_i = (n-1) z_i lag_i / Σz² over every permutation: of the
    other n-1 values (conditional) and of all n values (total). Plain loops, n <= 8."""
    import itertools

    n = len(z)
    w = adj / adj.sum(1, keepdims=True)
    den = z @ z
    cond = np.empty((2, n))
    for i in range(n):
        others = np.delete(np.arange(n), i)
        zp = np.array(list(itertools.permutations(z[others])))      # (n-1)! x (n-1)
        ii = (n - 1) * z[i] * (zp @ w[i, others]) / den
        cond[:, i] = ii.mean(), ii.var()
    zp = z[np.array(list(itertools.permutations(range(n))))]        # n! x n
    ii = (n - 1) * zp * (zp @ w.T) / den
    return cond, np.vstack([ii.mean(0), ii.var(0)])


@pytest.mark.parametrize("case", ["chords", "hub"])
def test_local_moments_are_exact_permutation_moments(case):
    """EIi/VIi against brute force over all (n-1)! and n! permutations (n = 7 and 8)."""
    if case == "chords":     # 7-ring with three chords, degrees 2..4
        n = 7
        edges = [(i, (i + 1) % n) for i in range(n)] + [(0, 3), (2, 5), (1, 4)]
    else:                    # 8 cells: a hub touching all others (conditional Var = 0), a 7-ring
        n = 8
        edges = [(0, i) for i in range(1, n)] + [(i, i % 7 + 1) for i in range(1, n)]
    adj = np.zeros((n, n))
    for i, j in edges:
        adj[i, j] = adj[j, i] = 1
    x = np.random.default_rng(n).gamma(1.5, 1.0, n)        # skewed: the kurtosis term matters
    vals = pd.Series(x, index=np.arange(n))
    cond, tot = _enumerated_moments(x - x.mean(), adj)
    for moments, ref in (("conditional", cond), ("total", tot)):
        lo = lisa(vals, _edge_table(edges), permutations=0, moments=moments)
        np.testing.assert_allclose(lo.EIi, ref[0], rtol=1e-10, atol=1e-13, err_msg=moments)
        np.testing.assert_allclose(lo.VIi, ref[1], rtol=1e-10, atol=1e-13, err_msg=moments)
    if case == "hub":
        lo = lisa(vals, _edge_table(edges), permutations=0)
        assert cond[1, 0] < 1e-25 and lo.VIi[0] == 0.0
        assert np.isnan(lo.ZIi[0]) and np.isnan(lo.p_norm[0]) and lo.cluster[0] == "NS"


_REF = Path(__file__).parent / "reference"


@pytest.mark.parametrize("case", ["columbus", "tissue"])
def test_local_moments_match_recorded_spdep(case):
    """spdep 1.2-7 localmoran() figures recorded by tests/reference/spdep_localmoran.R.

    mlvar=TRUE (spdep's default): Z.Ii and p equal ours for either `conditional`; its Ii,
    E.Ii, Var.Ii are ours scaled by n/(n-1), (n/(n-1))². mlvar=FALSE: the same Ii as ours
    with the n-scaled moments, so its Z.Ii is (Ii - E.Ii)/sqrt(Var.Ii) of mixed scales.
    """
    ref = pd.read_csv(_REF / f"spdep_localmoran_{case}.csv")
    ct = pd.read_csv(_REF / f"spdep_edges_{case}.csv").assign(frame=0, length=1.0)
    first = ref[ref.conditional & ref.mlvar]
    vals = pd.Series(first.x.to_numpy(), index=first.id.to_numpy())
    n = len(vals)
    s = n / (n - 1)
    for cond in (True, False):
        lo = lisa(vals, ct, permutations=0, moments="conditional" if cond else "total")
        lo = lo.set_index("label")
        for ml in (True, False):
            r = ref[(ref.conditional == cond) & (ref.mlvar == ml)].set_index("id").loc[lo.index]
            msg = f"{case} conditional={cond} mlvar={ml}"
            np.testing.assert_allclose(lo.Ii * (s if ml else 1.0), r.Ii, rtol=1e-10, atol=1e-12,
                                       err_msg=msg)
            np.testing.assert_allclose(lo.EIi * s, r["E.Ii"], rtol=1e-10, atol=1e-14, err_msg=msg)
            if ml or cond:   # mlvar=FALSE, conditional=FALSE: spdep's kurtosis uses n-1
                np.testing.assert_allclose(lo.VIi * s * s, r["Var.Ii"], rtol=1e-10, atol=1e-14,
                                           err_msg=msg)
            if ml:
                np.testing.assert_allclose(lo.ZIi, r["Z.Ii"], rtol=1e-10, atol=1e-12, err_msg=msg)
                np.testing.assert_allclose(lo.p_norm, r.p, rtol=1e-9, atol=1e-14, err_msg=msg)
            else:
                np.testing.assert_allclose((lo.Ii - r["E.Ii"]) / np.sqrt(r["Var.Ii"]), r["Z.Ii"],
                                           rtol=1e-10, atol=1e-12, err_msg=msg)


def test_columbus_conditional_and_total_moments_against_esda():
    """libpysal's Columbus crime example (queen contiguity, shipped with libpysal): esda's
    EIc/VIc and EI/VI; the two nulls give clearly different z, and clusters at
    permutations=0 follow the chosen moments' p_norm."""
    from libpysal import examples
    from libpysal.io import open as ps_open

    f = ps_open(examples.get_path("columbus.gal"))
    w = f.read()
    f.close()
    f = ps_open(examples.get_path("columbus.dbf"))
    y = np.array(f.by_col("CRIME"))
    f.close()
    ids = np.asarray(w.id_order, dtype=np.int64)
    ct = _edge_table([(int(i), int(j)) for i in w.neighbors for j in w.neighbors[i]])
    vals = pd.Series(y, index=ids)
    w.transform = "r"
    ml = esda.Moran_Local(y, w, permutations=0)
    n = len(y)
    c = (n - 1) / n
    lc = lisa(vals, ct, permutations=0).set_index("label").loc[ids]
    lt = lisa(vals, ct, permutations=0, moments="total").set_index("label").loc[ids]
    np.testing.assert_allclose(lc.EIi, c * ml.EIc, rtol=1e-10)
    np.testing.assert_allclose(lc.VIi, c * c * ml.VIc, rtol=1e-10)
    np.testing.assert_allclose(lt.EIi, c * ml.EI, rtol=1e-10)
    np.testing.assert_allclose(lt.VIi, c * c * ml.VI, rtol=1e-10)
    rel = np.abs(lc.ZIi - lt.ZIi) / np.abs(lt.ZIi)
    assert rel.median() > 0.2 and np.abs(lc.ZIi - lt.ZIi).max() > 1.0
    for lo in (lc, lt):
        assert ((lo.cluster != "NS") == (lo.p_norm < 0.05)).all()
    assert (lc.cluster != lt.cluster).sum() >= 3


# ---------------------------------------------------------------------- permutations
def _small_graph():
    lab = voronoi_tissue((70, 70), 20, seed=11)
    ct = contacts(lab)
    labels = np.unique(lab[lab > 0])
    rng = np.random.default_rng(4)
    x = rng.normal(size=len(labels)) + 0.8 * np.linspace(-1, 1, len(labels))
    return ct, pd.Series(x, index=labels)


def test_conditional_permutation_tails_match_exact_enumeration():
    """The kernel's tail counts are Binomial(P, exact tail probability), seed after seed.

    Exact conditional-permutation tails come from enumerating every k-subset of the other
    n - 1 values (epitool._reference.spatial). For each cell and tail, the z-scores of 20 runs
    (seeds 0..19, P = 20,000) must have |mean| * sqrt(20) < 4.5 and sum of squares < 55
    (chi2 with 20 dof; Bonferroni over 40 tails, family error < 3e-3). Power > 0.9 against
    a tail-probability bias of 0.0045 at q = 0.5 (0.002 at q = 0.05); a 3-fold variance
    inflation (dependent draws) is caught per tail with probability 0.57, so in at least
    one of the 40 with near certainty.
    """
    ct, vals = _small_graph()
    adj = _dense(ct, vals.index)
    x = vals.to_numpy()
    z = x - x.mean()
    deg = adj.sum(1).astype(np.int64)
    P, runs = 20_000, 20
    exact = np.array([naive.exact_conditional_tails(x, adj, i) for i in range(len(x))])
    zs = []
    for seed in range(runs):
        ge, le = spatial._lisa_tail_counts(z, adj @ z, deg, P, np.random.default_rng(seed))
        zs.append((np.c_[ge, le] / P - exact) / np.sqrt(exact * (1 - exact) / P))
    zs = np.array(zs)
    assert np.all(np.abs(zs.mean(0)) * np.sqrt(runs) < 4.5)
    assert np.all((zs ** 2).sum(0) < 55.0)


def test_kernel_pvalues_match_naive_permutation():
    """Same check against the slow explicit sampler (different randomness, same law)."""
    ct, vals = _small_graph()
    adj = _dense(ct, vals.index)
    P = 2000
    ref = naive.naive_conditional_p(vals.to_numpy(), adj, P, np.random.default_rng(2))
    ours = lisa(vals, ct, permutations=P, seed=3).p_sim.to_numpy()
    sd = np.sqrt(2 * ref * (1 - ref) / P) + 1e-4
    assert np.all(np.abs(ours - ref) < 4.5 * sd + 2 / (P + 1))


@pytest.mark.filterwarnings("ignore::scipy.sparse.SparseEfficiencyWarning")
def test_permutation_pvalues_agree_with_esda_in_distribution():
    """ours - esda per cell has mean 0 and sd <= sqrt(2 q (1-q) / P) (q: exact tail).

    Both samplers are exact conditional permutations with the same folded rule, so each
    cell's p has the same distribution. A per-cell |difference| > 4.5 sd (Bonferroni over
    20 cells) fails; a shift of 0.02 at q = 0.5 (0.009 at q = 0.05) in either sampler is
    detected with power > 0.9 at P = 9,999.
    """
    ct, vals = _small_graph()
    adj = _dense(ct, vals.index)
    x = vals.to_numpy()
    P = 9999
    w = to_weights(ct, ids=vals.index, transform="r")
    ml = esda.Moran_Local(x, w, permutations=P, seed=12345, n_jobs=1)
    ours = lisa(vals, ct, permutations=P, seed=5).p_sim.to_numpy()
    for i in range(len(x)):
        q_ge, _ = naive.exact_conditional_tails(x, adj, i)
        sd = np.sqrt(2 * q_ge * (1 - q_ge) / P) + 1e-6
        assert abs(ours[i] - ml.p_sim[i]) < 4.5 * sd + 2 / (P + 1), (i, ours[i], ml.p_sim[i])


def test_global_permutation_distribution_has_randomisation_moments():
    """Free permutations of z: mean of I = E[I], variance = Var_rand[I] (exact moments)."""
    _, ct, vals = _tissue(n=100, seed=9)
    a = _dense(ct, vals.index)
    x = vals.to_numpy()
    z = x - x.mean()
    deg = a.sum(1).astype(np.int64)
    indptr = np.r_[0, np.cumsum(deg)]
    indices = np.concatenate([np.flatnonzero(r) for r in a]).astype(np.int64)
    P = 20_000
    sims = spatial._moran_sims(z, indptr, indices, P, 42) / (z @ z)
    m = moran(vals, ct, permutations=0).iloc[0]
    assert abs(sims.mean() - m.EI) < 4.5 * np.sqrt(m.VI_rand / P)
    kurt = stats.kurtosis(sims, fisher=False)
    assert abs(sims.var() / m.VI_rand - 1) < 4.5 * np.sqrt((kurt - 1) / P)


def test_null_false_positive_rates():
    """Random values on a real graph: folded flags ~2α, two-sided ~α (docs/spatial.md).

    Expected with P = 999: folded P(min + 1 <= 49) = 2·49/1000 = 0.098, two-sided
    2·24/1000 = 0.048. 6,000 cell tests: binomial sd 0.004 / 0.003 (x2 allowed for the
    dependence between neighbouring cells' statistics).
    """
    lab = voronoi_tissue((400, 400), 1500, seed=21)
    ct = contacts(lab)
    labels = np.unique(lab[lab > 0])
    rng = np.random.default_rng(8)
    flag_f, flag_t = [], []
    for rep in range(4):
        vals = pd.Series(rng.normal(size=len(labels)), index=labels)
        f = lisa(vals, ct, seed=rep)
        t = lisa(vals, ct, seed=rep, rule="two-sided")
        np.testing.assert_array_equal(t.p_sim, np.minimum(1, 2 * f.p_sim))
        flag_f.append(f.cluster != "NS")
        flag_t.append(t.cluster != "NS")
    fpr_f = np.mean(np.concatenate(flag_f))
    fpr_t = np.mean(np.concatenate(flag_t))
    assert abs(fpr_f - 0.098) < 2 * 2.6 * 0.0038
    assert abs(fpr_t - 0.048) < 2 * 2.6 * 0.0028


def test_seed_gives_bit_identical_results():
    _, ct, vals = _tissue(n=60)
    a = lisa(vals, ct, seed=7)
    b = lisa(vals, ct, seed=np.random.default_rng(7))
    pd.testing.assert_frame_equal(a, b)
    pd.testing.assert_frame_equal(moran(vals, ct, seed=3), moran(vals, ct, seed=3))
    assert not np.array_equal(lisa(vals, ct, seed=8).p_sim, a.p_sim)
    import numba

    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        pd.testing.assert_frame_equal(lisa(vals, ct, seed=7), a)
    finally:
        numba.set_num_threads(old)


def test_clusters_rims_and_fdr():
    _, ct, vals = _tissue(n=200, smooth=20, noise=0.05)
    lo = lisa(vals, ct, seed=1)
    sig = lo.p_sim < 0.05
    assert (lo.cluster[sig] == lo.quadrant[sig]).all() and (lo.cluster[~sig] == "NS").all()
    assert (lo.cluster == "HH").sum() > 10 and (lo.cluster == "LL").sum() > 10
    # rim: a non-core cell touching an HH / LL core, by a plain loop over contacts
    cl = dict(zip(lo.label, lo.cluster))
    touch = {lab: set() for lab in lo.label}
    for f, g in zip(ct.focal, ct.neighbor):
        if cl[g] in ("HH", "LL"):
            touch[f].add(cl[g])
    for lab, c, r in zip(lo.label, lo.cluster, lo.rim):
        want = None
        if c not in ("HH", "LL") and touch[lab]:
            want = "mixed" if len(touch[lab]) == 2 else next(iter(touch[lab]))
        assert (None if pd.isna(r) else r) == want, lab
    fd = lisa(vals, ct, seed=1, fdr=True)
    np.testing.assert_allclose(fd.q_sim, stats.false_discovery_control(fd.p_sim, method="bh"))
    assert ((fd.cluster != "NS") == (fd.q_sim < 0.05)).all()
    assert (fd.cluster != "NS").sum() <= (lo.cluster != "NS").sum()
    # without permutations clusters come from the normal approximation
    an = lisa(vals, ct, permutations=0)
    assert an.p_sim.isna().all() and ((an.cluster != "NS") == (an.p_norm < 0.05)).all()


# ---------------------------------------------------------------------------- guards
def test_island_and_nan_cells_are_excluded_and_flagged():
    _, ct, vals = _tissue(n=80, seed=5)
    vals = vals.copy()
    nan_label = int(vals.index[10])
    vals.loc[nan_label] = np.nan
    vals.loc[10_000] = 5.0  # a cell without any contact: an island
    lo = lisa(vals, ct, permutations=0)
    st = lo.set_index("label").status
    assert st[nan_label] == "missing" and st[10_000] == "island"
    bad = lo.status != "ok"
    assert lo.loc[bad, ["Ii", "EIi", "VIi", "ZIi", "p_norm", "z"]].isna().all().all()
    assert lo.loc[bad, "cluster"].isna().all() and lo.loc[bad, "quadrant"].isna().all()
    # the others equal esda on the graph without the excluded cells
    keep = lo.label[~bad].to_numpy()
    w = to_weights(ct, ids=keep, transform="r")
    ml = esda.Moran_Local(vals.loc[keep].to_numpy(), w, permutations=0)
    np.testing.assert_allclose(lo.Ii[~bad], ml.Is, rtol=1e-10, atol=1e-12)
    c = (len(keep) - 1) / len(keep)
    np.testing.assert_allclose(lo.VIi[~bad], c * c * ml.VIc, rtol=1e-10, atol=1e-14)
    m = moran(vals, ct, permutations=0).iloc[0]
    assert (m.n, m.n_islands, m.n_missing) == (len(keep), 1, 1)
    np.testing.assert_allclose(m.I, esda.Moran(vals.loc[keep].to_numpy(), w, permutations=0).I,
                               rtol=1e-10)


def test_nan_neighbour_makes_an_island():
    # a 5-cycle, and cell 8 whose only neighbour 9 has no value
    edges = [(1, 2), (2, 3), (3, 4), (4, 5), (5, 1), (8, 9)]
    ct = pd.DataFrame({"frame": 0, "focal": [a for a, b in edges] + [b for a, b in edges],
                       "neighbor": [b for a, b in edges] + [a for a, b in edges], "length": 1.0})
    vals = pd.Series([1.0, 2.0, 4.0, 3.0, 0.5, 7.0, np.nan], index=[1, 2, 3, 4, 5, 8, 9])
    lo = lisa(vals, ct, permutations=99)
    assert lo.set_index("label").status.to_dict() == {1: "ok", 2: "ok", 3: "ok", 4: "ok",
                                                      5: "ok", 8: "island", 9: "missing"}
    assert lo.set_index("label").n_valid_neighbors[8] == 0


def test_constant_values_give_no_clusters_and_warn():
    _, ct, vals = _tissue(n=50)
    const = pd.Series(3.25, index=vals.index)
    with pytest.warns(EpitoolWarning, match="equal"):
        lo = lisa(const, ct)
    assert (lo.cluster == "NS").all() and lo.Ii.isna().all() and lo.p_sim.isna().all()
    with pytest.warns(EpitoolWarning, match="equal"):
        m = moran(const, ct)
    assert np.isnan(m.I[0])


def test_cell_at_the_mean_is_never_significant():
    """z_i = 0 ties every permutation: p = 1 (esda's ">=" count reports p = 1/(P+1))."""
    ct, vals = _small_graph()
    x = np.r_[np.arange(-9.0, 10.0), 0.0]  # mean exactly 0; two cells at the mean
    vals = pd.Series(np.random.default_rng(0).permutation(x), index=vals.index)
    lo = lisa(vals, ct, permutations=999)
    at_mean = lo.z == 0.0
    assert at_mean.sum() == 2
    assert (lo.p_sim[at_mean] == 1.0).all() and (lo.cluster[at_mean] == "NS").all()


@pytest.mark.parametrize("n", [1, 2])
def test_fewer_than_three_cells_is_an_input_error(n):
    ct = pd.DataFrame({"frame": [0, 0], "focal": [1, 2], "neighbor": [2, 1], "length": [3.0, 3.0]})
    vals = pd.Series([1.0, 2.0][:n], index=[1, 2][:n])
    with pytest.raises(InputError, match="at least 3"):
        lisa(vals, ct)
    with pytest.raises(InputError, match="at least 3"):
        moran(vals, ct)


def test_disconnected_components_match_esda():
    lab1 = voronoi_tissue((120, 120), 40, seed=1)
    lab2 = voronoi_tissue((120, 120), 30, seed=2)
    lab2 = np.where(lab2 > 0, lab2 + 100, 0)
    ct = pd.concat([contacts(lab1), contacts(lab2)], ignore_index=True)
    labels = np.r_[np.arange(1, 41), np.arange(101, 131)]
    vals = pd.Series(np.random.default_rng(3).normal(size=70), index=labels)
    w = to_weights(ct, ids=labels, transform="r")
    ml = esda.Moran_Local(vals.to_numpy(), w, permutations=0)
    lo = lisa(vals, ct, permutations=0)
    np.testing.assert_allclose(lo.Ii, ml.Is, rtol=1e-10, atol=1e-12)
    mi = esda.Moran(vals.to_numpy(), w, permutations=0)
    np.testing.assert_allclose(moran(vals, ct, permutations=0).VI_rand[0], mi.VI_rand, rtol=1e-10)


def test_weights_and_contacts_are_never_mutated():
    _, ct, vals = _tissue(n=50)
    before = ct.copy()
    w = to_weights(ct, ids=vals.index)
    w.transform = "b"
    wts = {k: list(v) for k, v in w.weights.items()}
    lo_w = lisa(vals, w, seed=2)
    lo_c = lisa(vals, ct, seed=2)
    pd.testing.assert_frame_equal(lo_w, lo_c)
    moran(vals, w)
    correlogram(vals, w, max_order=2, permutations=9)
    assert w.transform == "B" and {k: list(v) for k, v in w.weights.items()} == wts
    pd.testing.assert_frame_equal(ct, before)


# ---------------------------------------------------------------------------- movies
def test_movie_frames_match_single_frame_calls():
    frames = [voronoi_tissue((120, 120), 40, seed=s) for s in range(3)]
    ct = contacts(np.stack(frames))
    rng = np.random.default_rng(0)
    cells = pd.concat([pd.DataFrame({"frame": t, "label": np.arange(1, 41),
                                     "mean_actin": rng.normal(size=40)}) for t in range(3)])
    lo = lisa(cells, ct, column="mean_actin", seed=1)
    mo = moran(cells, ct, column="mean_actin", permutations=0)
    assert lo.frame.tolist() == [0] * 40 + [1] * 40 + [2] * 40 and len(mo) == 3
    for t in range(3):
        one = cells[cells.frame == t].set_index("label").mean_actin
        ct1 = contacts(frames[t])
        single = lisa(one, ct1, permutations=0)
        part = lo[lo.frame == t].reset_index(drop=True)
        for col in ("Ii", "EIi", "VIi", "ZIi", "p_norm", "quadrant"):
            pd.testing.assert_series_equal(part[col], single[col])
        assert mo.I[t] == moran(one, ct1, permutations=0).I[0]
    series = cells.set_index(["frame", "label"]).mean_actin
    pd.testing.assert_frame_equal(lisa(series, ct, seed=1), lo)


# ----------------------------------------------------------------------- correlogram
def test_correlogram_matches_shortest_path_twin_and_esda():
    _, ct, vals = _tissue(n=120, seed=4)
    cg = correlogram(vals, ct, max_order=4, permutations=0)
    a = _dense(ct, vals.index)
    x = vals.to_numpy()
    for k in range(1, 5):
        wk = naive.exact_order_adjacency(a, k)
        keep = wk.sum(1) > 0
        wk = wk[np.ix_(keep, keep)]
        ref = naive.naive_global_moran(x[keep], naive.row_standardise(wk))
        row = cg[cg.order == k].iloc[0]
        assert row.n_pairs == wk.sum() / 2 and row.n == keep.sum()
        for key in ("I", "EI", "VI_norm", "VI_rand"):
            np.testing.assert_allclose(row[key], ref[key], rtol=1e-10)
    m = moran(vals, ct, permutations=0).iloc[0]
    np.testing.assert_allclose(cg.I[0], m.I, rtol=1e-12)
    # esda at order 2, through libpysal's own higher-order weights
    from libpysal.weights import higher_order

    w2 = higher_order(to_weights(ct, ids=vals.index), 2, silence_warnings=True)
    w2.transform = "r"
    np.testing.assert_allclose(cg.I[1], esda.Moran(x, w2, permutations=0).I, rtol=1e-10)
    pe = correlogram(vals, ct, max_order=2, permutations=99, seed=1)
    assert pe.p_sim[0] == 0.01  # strong order-1 autocorrelation: no permutation beats it


# ------------------------------------------- compiled paths against the old ones (issue 21)
@pytest.mark.parametrize("periodic,max_order", [(False, 6), (True, 9)])
def test_bfs_rings_equal_sparse_product_rings(periodic, max_order):
    """The breadth-first ring builder gives exactly the old sparse-product rings (same
    pairs, same (row, col) order), here with missing cells and two components."""
    lab, ct, vals = _tissue(n=200, seed=7, periodic=periodic)
    # a second, disjoint copy of the tissue: two components
    labels = np.r_[vals.index, vals.index + lab.max()]
    ct2 = pd.concat([ct, ct.assign(focal=ct.focal + lab.max(), neighbor=ct.neighbor + lab.max())])
    a, b = spatial._edges(labels, ct2.focal.to_numpy(), ct2.neighbor.to_numpy())
    finite = np.ones(len(labels), bool)
    finite[::13] = False
    ok = finite[a] & finite[b]
    new = spatial._order_rings(len(labels), a[ok], b[ok], max_order)
    old = naive.order_rings_sparse(len(labels), a[ok], b[ok], max_order)
    assert len(new) == len(old) == max_order
    for (r1, c1), (r0, c0) in zip(new, old):
        np.testing.assert_array_equal(r1, r0)
        np.testing.assert_array_equal(c1, c0)
    assert len(new[-1][0]) > 0


@pytest.mark.parametrize("perms", [1, 15, 16, 17, 203])
def test_batched_moran_permutations_bit_identical_to_loop(perms, monkeypatch):
    """Cell-order kernel: lanes, breadth-first storage and the counter-based stream change
    no bit. Pair kernel (each unordered edge once): the same permutations, the numerators
    summed in another order, equal to 1e-12 of their scale."""
    _, ct, vals = _tissue(n=300, seed=8)
    a, b = spatial._edges(vals.index.to_numpy(), ct.focal.to_numpy(), ct.neighbor.to_numpy())
    g = spatial._graph(len(vals), a, b, np.ones(len(vals), bool))
    z = vals.to_numpy() - vals.mean()
    monkeypatch.setattr(spatial, "_FISHER_YATES_SIMS", True)   # the kernels before the lanes
    old = naive.moran_sims_loop(z, g.indptr, g.indices, perms, 2**62 + 12345)
    pairs = spatial._moran_sims(z, g.indptr, g.indices, perms, 2**62 + 12345)
    np.testing.assert_allclose(pairs, old, rtol=0, atol=1e-12 * np.abs(old).max())
    assert not np.array_equal(pairs, old) or perms == 1   # really the other summation
    monkeypatch.setattr(spatial, "_CELL_ORDER_SIMS", True)
    cell = spatial._moran_sims(z, g.indptr, g.indices, perms, 2**62 + 12345)
    assert np.array_equal(cell, old)


def test_pair_permutations_same_p_sim_as_cell_order(monkeypatch):
    """Moran and correlogram through the pair kernel: the same tables as the cell-order
    kernel (p_sim counts identical; every other column untouched by the kernel), on a
    tissue with smooth values, with noise, and with ties (binary values)."""
    _, ct, vals = _tissue(n=600, seed=12)
    rng = np.random.default_rng(5)
    cases = [vals, pd.Series(rng.normal(size=len(vals)), index=vals.index),
             pd.Series((vals > vals.median()).astype(float).to_numpy(), index=vals.index)]
    monkeypatch.setattr(spatial, "_FISHER_YATES_SIMS", True)   # the kernels before the lanes
    for v in cases:
        new_m = moran(v, ct, permutations=999, seed=3)
        new_c = correlogram(v, ct, max_order=5, permutations=199, seed=3)
        monkeypatch.setattr(spatial, "_CELL_ORDER_SIMS", True)
        old_m = moran(v, ct, permutations=999, seed=3)
        old_c = correlogram(v, ct, max_order=5, permutations=199, seed=3)
        monkeypatch.setattr(spatial, "_CELL_ORDER_SIMS", False)
        pd.testing.assert_frame_equal(new_m, old_m, check_exact=True)
        pd.testing.assert_frame_equal(new_c, old_c, check_exact=True)


def _old_paths(monkeypatch):
    """Run moran/correlogram through the kernels they had before issue 21."""
    def run_old(tasks, permutations, rule):
        for t in tasks:
            sims = naive.moran_sims_loop(t.z, t.indptr, t.indices, permutations, t.seed)
            ge, le = np.sum(sims >= t.num - t.tol), np.sum(sims <= t.num + t.tol)
            t.row["p_sim"] = float(spatial._p_from_counts(np.array([ge]), np.array([le]),
                                                          permutations, rule)[0])
        tasks.clear()
    monkeypatch.setattr(spatial, "_run_sims", run_old)
    monkeypatch.setattr(spatial, "_order_rings", naive.order_rings_sparse)
    # issue 21 point 1: np.unique edges, rings listed and re-graphed, NumPy Moran terms,
    # the LISA kernel that scans each drawn row
    monkeypatch.setattr(spatial, "_edges", spatial._edges_unique)
    monkeypatch.setattr(spatial, "_LIST_RINGS", True)
    monkeypatch.setattr(spatial, "_NUMPY_MORAN_TERMS", True)
    monkeypatch.setattr(spatial, "_SCAN_POOL_ROWS", True)


def test_moran_and_correlogram_bit_identical_to_old_paths(monkeypatch):
    """Several frames (tasks on threads), missing values, both rules: every number of LISA,
    Moran and the correlogram equal to the paths before issue 21 (and before its point 1)."""
    import numba

    frames = []
    cts = []
    for t in range(3):
        _, ct, vals = _tissue(n=150, seed=10 + t)
        v = vals.copy()
        v.iloc[::11] = np.nan
        frames.append(pd.DataFrame({"frame": t, "label": v.index, "x": v.to_numpy()}))
        cts.append(ct.assign(frame=t))
    cells = pd.concat(frames, ignore_index=True)
    ct = pd.concat(cts, ignore_index=True)
    runs = {}
    for name in ("new", "new 1 thread", "old", "lanes", "lanes 1 thread"):
        with monkeypatch.context() as m:
            if name == "old":
                _old_paths(m)
            if not name.startswith("lanes"):   # the permutations before the lanes
                m.setattr(spatial, "_FISHER_YATES_SIMS", True)
            threads = numba.get_num_threads()
            if name.endswith("1 thread"):
                numba.set_num_threads(1)
            try:
                rng = np.random.default_rng(5)
                runs[name] = (lisa(cells, ct, column="x", seed=rng, permutations=199),
                              lisa(cells, ct, column="x", seed=rng, permutations=0, fdr=True),
                              moran(cells, ct, column="x", seed=rng, permutations=333),
                              correlogram(cells, ct, column="x", seed=rng, max_order=5,
                                          permutations=77),
                              correlogram(cells, ct, column="x", seed=3, max_order=3,
                                          permutations=40, rule="two-sided"))
            finally:
                numba.set_num_threads(threads)
    for name in ("new", "new 1 thread"):
        for got, want in zip(runs[name], runs["old"]):
            pd.testing.assert_frame_equal(got, want, check_exact=True)
    assert runs["old"][3].p_sim.notna().all()
    # the lanes: other draws of the same null -- LISA and every column but Moran's and the
    # correlogram's p_sim unchanged, those within Monte Carlo error, and one thread or two
    # give the same bits
    for got, want in zip(runs["lanes 1 thread"], runs["lanes"]):
        pd.testing.assert_frame_equal(got, want, check_exact=True)
    for k, (got, want) in enumerate(zip(runs["lanes"], runs["old"])):
        if k < 2:
            pd.testing.assert_frame_equal(got, want, check_exact=True)
            continue
        pd.testing.assert_frame_equal(got.drop(columns="p_sim"), want.drop(columns="p_sim"),
                                      check_exact=True)
        perms, f = ((333, 1), (77, 1), (40, 2))[k - 2]     # f: two-sided p is 2x the folded
        q = want.p_sim.to_numpy() / f
        sd = np.sqrt(2 * q * (1 - q) / perms)               # difference of two estimates
        assert np.all(np.abs(got.p_sim.to_numpy() - want.p_sim.to_numpy())
                      <= f * (4.5 * sd + 2.0 / (perms + 1))), k


@pytest.mark.parametrize("shift,scale", [(0, 1), (-7, 1), (0, 10**12), (-10**12, 10**9)])
def test_compiled_edges_equal_numpy_unique(shift, scale):
    """Asymmetric, repeated, self and unknown contacts: the same arrays as np.unique; small
    labels (position table), negative and huge ones (binary search)."""
    rng = np.random.default_rng(4)
    for n, m in ((1, 3), (5, 40), (60, 500), (300, 100), (40, 5000)):
        labels = np.sort(rng.choice(10 * n + 5, n, replace=False)).astype(np.int64) * scale + shift
        pool = np.r_[labels, rng.integers(0, 10 * n + 5, 5) * scale + shift,   # not in the frame
                     labels[-1] + 1, labels[0] - 1]
        foc = rng.choice(pool, m)
        nei = np.where(rng.random(m) < 0.05, foc, rng.choice(pool, m))   # some self contacts
        got = spatial._edges(labels, foc, nei)
        want = spatial._edges_unique(labels, foc, nei)
        assert all(np.array_equal(g, w) and g.dtype == w.dtype for g, w in zip(got, want))
    _, ct, vals = _tissue(n=200, seed=2)
    got = spatial._edges(vals.index.to_numpy(), ct.focal.to_numpy(), ct.neighbor.to_numpy())
    want = spatial._edges_unique(vals.index.to_numpy(), ct.focal.to_numpy(), ct.neighbor.to_numpy())
    assert all(np.array_equal(g, w) for g, w in zip(got, want))
    e = np.empty(0, np.int64)
    assert all(len(x) == 0 for x in spatial._edges(vals.index.to_numpy(), e, e))


@pytest.mark.parametrize("perms", [1, 99, 999])
def test_marked_lisa_counts_equal_row_scan(perms):
    """The transposed-prefix / marked-row LISA kernel gives the row-scanning kernel's counts
    (hubs of high degree and cells at the mean included)."""
    _, ct, vals = _tissue(n=250, seed=6)
    a, b = spatial._edges(vals.index.to_numpy(), ct.focal.to_numpy(), ct.neighbor.to_numpy())
    hub = np.arange(1, 41)                                           # cell 0 touches 40 more
    a = np.r_[a, np.zeros(40, np.int64), hub]
    b = np.r_[b, hub, np.zeros(40, np.int64)]
    a, b = spatial._edges(np.arange(len(vals)), a, b)
    g = spatial._graph(len(vals), a, b, np.ones(len(vals), bool))
    z = vals.to_numpy() - vals.mean()
    z[7] = 0.0
    src = np.repeat(np.arange(len(z)), g.deg)
    lagsum = np.bincount(src, weights=z[g.indices], minlength=len(z))
    runs = []
    for scan in (True, False):
        spatial._SCAN_POOL_ROWS = scan
        try:
            runs.append(spatial._lisa_tail_counts(z, lagsum, g.deg, perms, np.random.default_rng(9)))
        finally:
            spatial._SCAN_POOL_ROWS = False
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    assert g.deg.max() > 40 and runs[1][0][7] == perms


def test_warnings_collected_per_thread():
    """Inside collect_warnings the statistics' warnings go to the list, in order; outside
    they are raised."""
    _, ct, vals = _tissue(n=40)
    const = pd.Series(1.0, index=vals.index)
    with spatial.collect_warnings() as got:
        lisa(const, ct, permutations=9)
        moran(const, ct, permutations=9)
    assert [type(w) for w in got] == [EpitoolWarning, EpitoolWarning]
    assert "local Moran" in str(got[0]) and "Moran's I" in str(got[1])
    with pytest.warns(EpitoolWarning, match="undefined"):
        moran(const, ct, permutations=9)


# --------------------------------------------------------------------------- inputs
def test_bad_inputs():
    _, ct, vals = _tissue(n=30)
    with pytest.raises(InputError, match="Series"):
        lisa(vals.to_numpy(), ct)
    with pytest.raises(InputError, match="more than once"):
        lisa(pd.concat([vals, vals.iloc[:1]]), ct)
    with pytest.raises(InputError, match="numeric"):
        lisa(pd.Series(["a"] * len(vals), index=vals.index), ct)
    with pytest.raises(InputError, match="alpha"):
        lisa(vals, ct, alpha=1.5)
    with pytest.raises(InputError, match="rule"):
        lisa(vals, ct, rule="greater")
    with pytest.raises(InputError, match="moments"):
        lisa(vals, ct, moments="randomisation")
    with pytest.raises(InputError, match="permutations"):
        moran(vals, ct, permutations=-1)
    with pytest.raises(InputError, match="contact table"):
        lisa(vals, ct.drop(columns="neighbor"))
    with pytest.raises(InputError, match="column="):
        lisa(vals.to_frame("v").reset_index(names="label"), ct)
    two = pd.concat([ct, ct.assign(frame=1)], ignore_index=True)
    with pytest.raises(InputError, match="frames"):
        lisa(vals, two)
    with pytest.raises(InputError, match="max_order"):
        correlogram(vals, ct, max_order=0)


# ------------------------------------------------------------------------------- CLI
def test_cli_lisa_end_to_end(tmp_path, capsys):
    import tifffile

    from epitool.cli import main
    from epitool.measure import measure_cells
    from epitool.plots import cluster_code_image

    labs = np.stack([voronoi_tissue((160, 160), 60, seed=s) for s in range(2)]).astype(np.uint16)
    rng = np.random.default_rng(0)
    img = ndimage.gaussian_filter(rng.normal(size=(2, 160, 160)), (0, 15, 15)) * 1e4 + 500
    tifffile.imwrite(tmp_path / "masks.tif", labs, imagej=True, metadata={"axes": "TYX"})
    tifffile.imwrite(tmp_path / "actin.tif", img.astype(np.float32), imagej=True,
                     metadata={"axes": "TYX"})
    out = tmp_path / "out"
    rc = main(["lisa", str(tmp_path / "masks.tif"), "--images", str(tmp_path / "actin.tif"),
               "--channel-names", "actin", "--value", "inv_area", "--out", str(out),
               "--permutations", "99", "--max-order", "3", "--correlogram-permutations", "9"])
    assert rc == 0
    for name in ("cells", "contacts", "lisa", "moran", "correlogram"):
        assert (out / f"{name}.parquet").is_file()
    assert (out / "maps" / "cluster_map_t0001.png").is_file() and (out / "moran_scatter.png").is_file()
    lt = pd.read_parquet(out / "lisa.parquet")
    cells = measure_cells(labs)
    vals = pd.Series(1.0 / cells.area.to_numpy(),
                     index=pd.MultiIndex.from_frame(cells[["frame", "label"]]))
    ref = lisa(vals, contacts(labs), permutations=0)
    np.testing.assert_allclose(lt.Ii, ref.Ii, rtol=1e-12)
    codes = tifffile.imread(out / "cluster_codes.tif")
    assert codes.shape == labs.shape and codes.dtype == np.uint8
    np.testing.assert_array_equal(codes[1], cluster_code_image(labs[1], lt[lt.frame == 1]))
    assert len(pd.read_parquet(out / "correlogram.parquet")) == 6
    rc = main(["lisa", str(tmp_path / "masks.tif"), "--value", "nope", "--out", str(tmp_path / "o2")])
    assert rc == 2 and "inv_area" in capsys.readouterr().err
    assert not (tmp_path / "o2").exists()


def test_stage_frames_on_threads_equal_serial_stage(tmp_path):
    """run_lisa with frames side by side on threads: every table bit for bit the serial
    path's, the warnings in the serial order (a frame of constant values), and write_lisa
    the same class codes and maps."""
    import tifffile

    from epitool import stages
    from epitool.movie import Movie

    labs = np.stack([voronoi_tissue((160, 160), 60, seed=s) for s in range(4)])
    movie = Movie(labels=labs, pixel_size=0.5)
    from epitool.measure import measure_cells

    cells = measure_cells(movie)
    cells.loc[cells.frame == 2, "area"] = 100.0         # frame 2: constant 1/area
    s = stages.LisaSettings(value="inv_area", permutations=99, correlogram_permutations=19,
                            max_order=4, map_frames=0)
    saved = stages.LISA_FRAME_THREADS
    runs = {}
    try:
        for th in (1, 2):
            stages.LISA_FRAME_THREADS = th
            res = stages.run_lisa(movie, cells, s)      # warnings collected into the result
            out = tmp_path / f"t{th}"
            out.mkdir()
            stages.write_lisa(res, out, movie=movie)
            runs[th] = (res, [str(w) for w in res.warnings], out)
    finally:
        stages.LISA_FRAME_THREADS = saved
    (r1, w1, o1), (r2, w2, o2) = runs[1], runs[2]
    for name in ("contacts", "lisa", "moran", "correlogram"):
        pd.testing.assert_frame_equal(getattr(r1, name), getattr(r2, name), check_exact=True)
    assert w1 == w2 and len(w1) >= 2 and "local Moran" in w1[0] and "Moran's I" in w1[1]
    assert np.array_equal(tifffile.imread(o1 / "cluster_codes.tif"), tifffile.imread(o2 / "cluster_codes.tif"))
    for t in range(4):
        name = f"maps/cluster_map_t{t:04d}.png"
        assert (o1 / name).read_bytes() == (o2 / name).read_bytes()


@pytest.mark.parametrize("max_order", [1, 3, 6, 9])
def test_ring_reach_equals_ring_counts(max_order):
    """The farthest ring of every cell (two sweeps per component, own searches for the
    rest) says which cells have order-k partners exactly as the ring counts do: a tissue,
    and one cut into small pieces and islands by removed cells."""
    for seed, cut in ((1, False), (2, True), (3, True)):
        lab = voronoi_tissue((160, 160), 120, seed=seed)
        if cut:
            lab[(lab % 3) == 0] = 0
        ct = contacts(lab, gap=0)
        labels = np.unique(lab[lab > 0])
        a, b = spatial._edges(labels, ct.focal.to_numpy(), ct.neighbor.to_numpy())
        reach = spatial._ring_reach(len(labels), a, b, max_order)
        counts = spatial._order_rings(len(labels), a, b, max_order, counts_only=True)
        assert np.array_equal(counts > 0, reach[:, None] > np.arange(max_order))
        if cut:
            assert (reach < max_order).any() or max_order == 1


def test_reuse_edges_serves_equal_inputs_only():
    """Inside reuse_edges the same inputs give the first call's arrays; changed contacts
    are computed afresh; outside, nothing is kept."""
    _, ct, vals = _tissue(n=120, seed=4)
    lab, foc, nei = vals.index.to_numpy(), ct.focal.to_numpy(), ct.neighbor.to_numpy()
    with spatial.reuse_edges():
        first = spatial._edges(lab, foc, nei)
        again = spatial._edges(lab.copy(), foc.copy(), nei.copy())
        assert again is first
        cut = spatial._edges(lab, foc[2:], nei[2:])
        assert cut is not first
        want = spatial._edges_unique(lab, foc[2:], nei[2:])
        assert all(np.array_equal(g, w) for g, w in zip(cut, want))
    assert spatial._edges(lab, foc, nei) is not first


@pytest.mark.parametrize("max_order", [1, 4, 9])
def test_single_search_rings_equal_two_pass(max_order, monkeypatch):
    """Rings from one search per cell on one thread (sources in cell order, levels sorted by
    counting, appended to each order's buffer; and the path before it, levels sorted by
    insertion and copied into place) = the counting + filling searches: a tissue with
    islands, a small one, and a dense random graph whose rings outgrow the buffers."""
    import numba

    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        cases = []
        for shape, n, cut in (((200, 200), 150, True), ((60, 60), 40, False)):
            lab = voronoi_tissue(shape, n, seed=n)
            if cut:
                lab[(lab % 5) == 0] = 0
            ct = contacts(lab, gap=0)
            labels = np.unique(lab[lab > 0])
            a, b = spatial._edges(labels, ct.focal.to_numpy(), ct.neighbor.to_numpy())
            cases.append((len(labels), a, b))
        # dense random graph: rings far above a tissue's size (the buffers grow)
        rng = np.random.default_rng(max_order)
        m = 60
        a, b = rng.integers(0, m, 900), rng.integers(0, m, 900)
        cases.append((m,) + spatial._edges(np.arange(m), a, b))
        for n_cells, a, b in cases:
            one = spatial._order_rings_csr(n_cells, a, b, max_order)
            monkeypatch.setattr(spatial, "_TWO_PASS_RINGS", True)
            two = spatial._order_rings_csr(n_cells, a, b, max_order)
            monkeypatch.setattr(spatial, "_TWO_PASS_RINGS", False)
            monkeypatch.setattr(spatial, "_INSERTION_RINGS", True)   # before _ring_cells
            ins = spatial._order_rings_csr(n_cells, a, b, max_order)
            monkeypatch.setattr(spatial, "_INSERTION_RINGS", False)
            for other in (two, ins):
                assert all(np.array_equal(u, v) and u.dtype == v.dtype for u, v in zip(one, other))
    finally:
        numba.set_num_threads(threads)


# ------------------------------ global Moran permutations in lanes (issue 21 point 1)
_M64 = 2**64 - 1


def _py_next(state):
    """splitmix64 in Python integers (the generator of epitool.spatial)."""
    state = (state + 0x9E3779B97F4A7C15) & _M64
    x = state
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _M64
    return state, x ^ (x >> 31)


def _py_bounded(state, w, s, digits):
    """``digits`` (1 or 2) uniform integers in [0, s) from the 32 bits ``w``: the value
    ``floor(w N / 2^32)`` (N = s**digits) written base s, rejected when
    ``w N mod 2^32 < 2^32 mod N`` (then the low half of the stream's next number)."""
    big = s ** digits
    while True:
        m = w * big
        if m % 2**32 >= 2**32 % big:
            v = m >> 32
            return state, (list(divmod(v, s)) if digits == 2 else [v])
        state, x = _py_next(state)
        w = x & 0xFFFFFFFF


def _py_draw4(state, s):
    state, x = _py_next(state)
    if s * s < 2**32:
        state, a = _py_bounded(state, x & 0xFFFFFFFF, s, 2)
        state, b = _py_bounded(state, x >> 32, s, 2)
        return state, a + b
    out = []
    for half in range(4):   # two numbers, low half first
        if half == 2:
            state, x = _py_next(state)
        state, v = _py_bounded(state, (x >> 32) if half % 2 else (x & 0xFFFFFFFF), s, 1)
        out += v
    return state, out


def _py_lane_sims(z, indptr, indices, perms, seed):
    """The lane kernel in plain Python: ``(numerators, permuted z per permutation, in
    cell order)``. Chunks of 128 permutations, each from its own stream (number c+1 of the
    seed's), blocks of 4 x 4 lanes shuffled in lockstep, rank-order pair sums."""
    n = len(z)
    pos, inv, _, _ = spatial._renumber(np.asarray(indptr, np.int64), np.asarray(indices, np.int64))
    k = np.diff(indptr)
    rows = []
    for r in range(n):
        i = inv[r]
        rows.append([(int(pos[j]), 1.0 / k[i] + 1.0 / k[j])
                     for j in indices[indptr[i]:indptr[i + 1]] if pos[j] > r])
    nums, arrangements = [], []
    for chunk in range(-(-perms // 128)):
        _, state = _py_next((seed + chunk * 0x9E3779B97F4A7C15) & _M64)
        lanes = [[[float(z[inv[r]]) for r in range(n)] for _ in range(4)] for _ in range(4)]
        for p0 in range(chunk * 128, min(perms, chunk * 128 + 128), 16):
            for sub in lanes:
                for a in range(n - 1, 0, -1):
                    state, idx = _py_draw4(state, a + 1)
                    for c, b in enumerate(idx):
                        sub[c][a], sub[c][b] = sub[c][b], sub[c][a]
            for sub in lanes:
                for y in sub:
                    num = 0.0
                    for r in range(n):
                        acc = 0.0
                        for v, w in rows[r]:
                            acc += w * y[v]
                        num += y[r] * acc
                    nums.append(num)
                    zp = np.empty(n)
                    zp[inv] = y
                    arrangements.append(zp)
            del nums[perms:], arrangements[perms:]
    return np.array(nums), arrangements


def test_lane_indices_equal_python_twin_and_are_uniform():
    """Bounded indices: the kernel's digit-by-digit products give the twin's divmod of
    ``floor(w s^2 / 2^32)`` (and one digit past 65,535), rejections included (bounds 46,341
    and 2^31 + 1 reject about half the words); small bounds are uniform (chi-square)."""
    bounds = np.array([2, 3, 7, 1000, 46341, 65535, 65536, 70001, 2**31 + 1, 2**32 - 1] * 300,
                      dtype=np.int64)
    got = spatial._draw4_seq(2**62 + 99, bounds)
    state, want = 2**62 + 99, []
    for s in bounds.tolist():
        state, v = _py_draw4(state, s)
        want.append(v)
    np.testing.assert_array_equal(got, np.array(want))
    assert np.all((got >= 0) & (got < bounds[:, None]))
    # the rejection-heavy bounds: about half their words are redrawn, the indices stay
    # uniform (mean within 4.5 sd)
    for s in (46341, 2**31 + 1):
        v = spatial._draw4_seq(5, np.full(20_000, s, np.int64)).ravel()
        assert abs(v.mean() - (s - 1) / 2) < 4.5 * s / np.sqrt(12 * v.size)
    for s in (2, 5, 6):
        v = spatial._draw4_seq(11, np.full(30_000, s, np.int64))
        pairs = np.r_[v[:, 0] * s + v[:, 1], v[:, 2] * s + v[:, 3]]   # one 32-bit word each
        counts = np.bincount(pairs, minlength=s * s)
        assert stats.chisquare(counts).pvalue > 1e-3, s


@pytest.mark.parametrize("perms", [1, 16, 150])
def test_lane_kernel_equals_python_twin(perms):
    """The compiled lanes (LLVM vectors, lockstep shuffles, chunked streams) give the plain
    Python twin's numerators bit for bit; every permutation is a rearrangement of z and its
    numerator is the definition ``Σ_i zp_i lag_i`` (cell order) to 1e-12."""
    _, ct, vals = _tissue(n=40, seed=13)
    a, b = spatial._edges(vals.index.to_numpy(), ct.focal.to_numpy(), ct.neighbor.to_numpy())
    g = spatial._graph(len(vals), a, b, np.ones(len(vals), bool))
    z = vals.to_numpy() - vals.mean()
    seed = 2**62 + 7
    got = spatial._moran_sims(z, g.indptr, g.indices, perms, seed)
    want, arrangements = _py_lane_sims(z, g.indptr, g.indices, perms, seed)
    assert np.array_equal(got, want)
    k = np.diff(g.indptr)
    for zp, num in zip(arrangements, got):
        assert np.array_equal(np.sort(zp), np.sort(z))
        lag = np.array([zp[g.indices[g.indptr[i]:g.indptr[i + 1]]].sum() / k[i] for i in range(len(z))])
        assert abs(num - float(zp @ lag)) <= 1e-12 * float(np.abs(zp) @ np.abs(lag))
    if perms == 150:   # two chunks: each its own stream, the arrangements all differ
        assert len({tuple(zp) for zp in arrangements}) == perms


def test_lane_chunks_independent_of_split():
    """A task's numerators are the same computed in one call, chunk by chunk, or in any
    runs of chunks (what the threads of _run_sims take)."""
    _, ct, vals = _tissue(n=300, seed=14)
    a, b = spatial._edges(vals.index.to_numpy(), ct.focal.to_numpy(), ct.neighbor.to_numpy())
    g = spatial._graph(len(vals), a, b, np.ones(len(vals), bool))
    z = vals.to_numpy() - vals.mean()
    perms = 999
    graph = spatial._lane_graph(g.indptr, g.indices)
    whole = np.empty(perms)
    spatial._lane_sims_into(z, *graph, perms, 77, 0, spatial._lane_chunks(perms), whole)
    parts = np.full(perms, np.nan)
    for lo, hi in ((5, 8), (0, 1), (1, 5)):
        spatial._lane_sims_into(z, *graph, perms, 77, lo, hi, parts)
    assert spatial._lane_chunks(perms) == 8 and np.array_equal(parts, whole)
    assert np.array_equal(spatial._moran_sims(z, g.indptr, g.indices, perms, 77), whole)


def test_lane_permutations_have_the_exact_permutation_distribution():
    """A 7-cell graph: the numerators of 100,800 lane permutations against all 5,040
    permutations (chi-square over the distinct values), and consecutive permutations --
    lanes of one vector, of one block, across blocks and chunks -- independent (chi-square of
    the quartile pairs)."""
    import itertools

    edges = [(0, 1), (0, 2), (1, 2), (2, 3), (3, 4), (3, 5), (4, 5), (1, 4), (5, 6), (2, 6)]
    n = 7
    adj = [[] for _ in range(n)]
    for i, j in edges:
        adj[i].append(j)
        adj[j].append(i)
    indptr = np.r_[0, np.cumsum([len(r) for r in adj])].astype(np.int64)
    indices = np.concatenate([sorted(r) for r in adj]).astype(np.int64)
    z = np.array([0.3, -1.2, 2.0, 0.7, -0.4, -1.4, 0.55])
    z = z - z.mean()
    k = np.diff(indptr)
    exact = []
    for p in itertools.permutations(range(n)):
        zp = z[list(p)]
        exact.append(sum(zp[i] * zp[indices[indptr[i]:indptr[i + 1]]].sum() / k[i] for i in range(n)))
    exact = np.round(np.array(exact), 9)
    values, expected = np.unique(exact, return_counts=True)
    P = 100_800
    sims = np.round(spatial._moran_sims(z, indptr, indices, P, 2024), 9)
    assert np.isin(sims, values).all()
    counts = np.array([np.sum(sims == v) for v in values])
    expected = expected * P / len(exact)
    assert len(values) > 100 and stats.chisquare(counts, expected).pvalue > 1e-3
    q = np.searchsorted(np.quantile(exact, [0.25, 0.5, 0.75]), sims, side="right")
    for lag in (1, 4, 16, 128):   # next lane, next vector, next block, next chunk
        for start in range(min(lag, 2)):
            a_, b_ = q[start:P - lag:2 * lag], q[start + lag::2 * lag][:len(q[start:P - lag:2 * lag])]
            table = np.zeros((4, 4))
            np.add.at(table, (a_, b_), 1)
            assert stats.chi2_contingency(table).pvalue > 1e-3, lag


@pytest.mark.filterwarnings("ignore::scipy.sparse.SparseEfficiencyWarning")
def test_lane_p_sim_agrees_with_previous_permutations_and_esda(monkeypatch):
    """Noise on a 300-cell tissue (p_sim across its range): the lanes' p_sim equals the
    previous cumulative Fisher-Yates kernel's and esda.Moran's within Monte Carlo error
    (9,999 permutations each), and the permuted I have one distribution (two-sample KS
    against both)."""
    _, ct, vals = _tissue(n=300, seed=15)
    w = to_weights(ct, ids=vals.index, transform="r")
    rng = np.random.default_rng(16)
    P = 9999
    ps = []
    a, b = spatial._edges(vals.index.to_numpy(), ct.focal.to_numpy(), ct.neighbor.to_numpy())
    g = spatial._graph(len(vals), a, b, np.ones(len(vals), bool))
    for case in range(4):
        v = pd.Series(rng.normal(size=len(vals)) + 0.15 * case * vals.to_numpy(), index=vals.index)
        new = moran(v, ct, permutations=P, seed=case).p_sim[0]
        with monkeypatch.context() as m:
            m.setattr(spatial, "_FISHER_YATES_SIMS", True)
            old = moran(v, ct, permutations=P, seed=case).p_sim[0]
        np.random.seed(case)
        ref = esda.Moran(v.to_numpy(), w, permutations=P)
        for other in (old, ref.p_sim):
            sd = np.sqrt(2 * other * (1 - other) / P)
            assert abs(new - other) <= 4.5 * sd + 2 / (P + 1), (case, new, other)
        ps.append(new)
        if case == 0:
            z = v.to_numpy() - v.mean()
            sims = spatial._moran_sims(z, g.indptr, g.indices, P, 3) / (z @ z)
            with monkeypatch.context() as m:
                m.setattr(spatial, "_FISHER_YATES_SIMS", True)
                prev = spatial._moran_sims(z, g.indptr, g.indices, P, 3) / (z @ z)
            assert stats.ks_2samp(sims, prev).pvalue > 1e-3
            assert stats.ks_2samp(sims, ref.sim).pvalue > 1e-3
    assert min(ps) < 0.2 and max(ps) > 0.2   # the cases span the range that matters
