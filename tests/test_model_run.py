"""epimodel scenes, stepper specialisation, storage, checkpoint/resume, CLI, hard cases."""

import numpy as np
import pytest

import epimodel as em
from epimodel.simulate import State, advance
from epimodel.stepper import stepper_source
from epitool.cli import main as cli_main
from epitool.errors import InputError

SCENES = __import__("pathlib").Path(__file__).resolve().parents[1] / "sample_data" / "scenes"


def _scene(**sections):
    d = {"tissue": {"cells": 64}, "run": {"steps": 400, "seed": 3}, "record": {"every": 50, "chunk": 3}}
    for k, v in sections.items():
        d.setdefault(k, {}).update(v)
    return em.Scene.from_dict(d)


# ---- scenes ---------------------------------------------------------------------------

def test_sample_scenes_parse_and_overrides():
    for name in ("mechanics", "motile", "hexagonal_solid"):  # this scenes
        s = em.Scene.from_toml(SCENES / f"{name}.toml")
        assert s.tissue.cells > 0
    s = em.Scene.from_toml(SCENES / "motile.toml", overrides=["tissue.cells=1000", "run.steps=2000",
                                                             "effects.motility.v0=0.5",
                                                             "run.method=heun"])
    assert (s.tissue.cells, s.run.steps, s.effects["motility"].v0, s.run.method) == (1000, 2000, 0.5, "heun")
    assert s.P0 == pytest.approx(3.9)
    # round trip through TOML text
    s2 = em.Scene.from_dict(__import__("tomllib").loads(s.to_toml()))
    assert s2.to_dict() == s.to_dict()


@pytest.mark.parametrize("bad,match", [
    ({"tissue": {"cells": "many"}}, "wrong type"),
    ({"tissue": {"celss": 10}}, "unknown key"),
    ({"run": {"method": "rk4"}}, "euler"),
    ({"effects": {"gravity": {}}}, "unknown effect"),
    ({"topology": {"t1_threshold": 0.1, "t1_length": 0.05}}, "must exceed"),
    ({"run": {"dt": -1.0}}, "run.dt"),
    ({"mechanics": {"p0": float("nan")}}, "mechanics.p0"),
    ({"effects": {"motility": {"v0": -1.0}}}, "v0"),
    ({"physics": {}}, "unknown scene section"),
])
def test_bad_scenes_are_input_errors(bad, match):
    with pytest.raises(InputError, match=match):
        em.Scene.from_dict(bad)


def test_missing_or_invalid_toml(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        em.Scene.from_toml(tmp_path / "nope.toml")
    p = tmp_path / "bad.toml"
    p.write_text("[tissue\ncells = 3")
    with pytest.raises(InputError, match="not valid TOML"):
        em.Scene.from_toml(p)


def test_stepper_contains_exactly_the_listed_effects():
    bare = stepper_source("euler", [])
    mot = stepper_source("euler", [em.Motility()])
    assert "motility" not in bare and "_e0_" not in bare
    assert "_motility_force" in mot and "_motility_update" in mot
    # Heun re-evaluates the geometry for its corrector inside the hot loop
    hot = stepper_source("heun", []).split("def _steps")[1].split("def run_block")[0]
    assert hot.count("_gf_slots(m, w") == 2  # the slot-table walk (the serial default)
    hot = stepper_source("heun", [], slots=False).split("def _steps")[1].split("def run_block")[0]
    assert hot.count("_geometry_forces(m, w") == 2
    hot = stepper_source("heun", [], threads=2).split("def _steps")[1].split("def run_block")[0]
    assert hot.count("_geometry_par(m, w") == 2


def test_an_effect_reading_edge_arrays_gets_the_unfused_kernels():
    class EdgeReader(em.Motility):
        uses_edges = True
    fused = stepper_source("euler", [em.Motility()]).split("def _steps")[1].split("def run_block")[0]
    plain = stepper_source("euler", [EdgeReader()]).split("def _steps")[1].split("def run_block")[0]
    assert "_hot_gf(" in fused and "_burst_gf(" in fused
    assert "_hot_gf(" not in plain and "_geometry_forces(" not in plain and "_gf_slots" not in plain
    fused = stepper_source("euler", [em.Motility()], slots=False).split("def _steps")[1].split("def run_block")[0]
    assert "_geometry_forces(" in fused


# ---- runs and storage ---------------------------------------------------------------

def test_simulate_records_frames_cells_events(tmp_path):
    sc = _scene(effects={"motility": {"v0": 0.3}})
    tr = em.simulate(sc, out=tmp_path / "run")
    fr = tr.frames
    assert list(fr["step"]) == list(range(0, 401, 50))
    assert (fr["n_cells"] == 64).all()
    assert len(list((tmp_path / "run" / "frames").glob("chunk_*.npz"))) == 3  # 9 frames / 3
    cells = tr.cells
    assert len(cells) == 9 * 64
    for c in ("frame", "cell_id", "label", "x", "y", "x_unwrapped", "area", "perimeter",
              "shape_index", "asphericity", "n_neighbors", "pressure", "sigma_xx", "theta"):
        assert c in cells.columns
    f0 = cells[cells.frame == 0]
    assert f0.area.sum() == pytest.approx(sc.tissue.cells / sc.tissue.density, rel=1e-9)
    np.testing.assert_allclose(f0.shape_index, f0.perimeter / np.sqrt(f0.area))
    # per-frame energy equals the energy of the recorded areas/perimeters
    last = cells[cells.frame == 8]
    e = np.sum(0.6 * (last.area - 1) ** 2 + 0.19 * (last.perimeter - 3.9) ** 2)
    assert fr.energy.iloc[-1] == pytest.approx(e, rel=1e-12)
    # T1 counts per frame add up to the event log
    assert fr.n_t1.sum() == (tr.events.kind == "t1").sum()
    assert fr.n_node_switch.sum() == (tr.events.kind == "node_switch").sum()
    ids, polys = tr.polygons(4)
    assert len(ids) == 64 and sum(len(p) for p in polys) == 6 * 64
    area = [0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]) for p in polys]
    np.testing.assert_allclose(area, cells[cells.frame == 4].area, rtol=1e-9)
    # polygon distribution sums to one
    pcols = [c for c in fr.columns if c.startswith("p") and c[1:].isdigit()]
    np.testing.assert_allclose(fr[pcols].sum(axis=1), 1.0)


def test_checkpoint_resume_is_bit_identical(tmp_path):
    sc = _scene(effects={"motility": {"v0": 0.5}}, run={"steps": 600}, record={"every": 40, "chunk": 2})
    full = em.simulate(sc, out=tmp_path / "full")
    part = em.simulate(sc, out=tmp_path / "part", stop_after=300)  # checkpoint at step 280
    with np.load(tmp_path / "part" / "checkpoint.npz") as z:
        assert int(z["step"]) == 280
    res = em.simulate(sc, out=tmp_path / "part", resume=True)
    assert part.path == res.path
    a, b = full.cells, res.cells
    assert a.shape == b.shape
    np.testing.assert_array_equal(a.to_numpy(), b.to_numpy())
    np.testing.assert_array_equal(full.frames.to_numpy(), res.frames.to_numpy())
    assert full.events.equals(res.events)
    with np.load(tmp_path / "full" / "checkpoint.npz") as z1, np.load(tmp_path / "part" / "checkpoint.npz") as z2:
        for k in z1.files:
            np.testing.assert_array_equal(z1[k], z2[k])


def test_resume_without_checkpoint_and_nonempty_out(tmp_path):
    with pytest.raises(InputError, match="cannot resume"):
        em.simulate(_scene(), out=tmp_path / "x", resume=True)
    (tmp_path / "y").mkdir()
    (tmp_path / "y" / "f").write_text("x")
    with pytest.raises(InputError, match="not empty"):
        em.simulate(_scene(), out=tmp_path / "y")


def test_step_size_guard_names_a_safe_dt(tmp_path):
    sc = _scene(run={"dt": 0.2})
    with pytest.raises(em.StepSizeError, match=r"use run.dt <= ([0-9.e-]+)") as exc:
        em.simulate(sc, out=tmp_path / "g")
    import re

    safe = float(re.search(r"run.dt <= ([0-9.e-]+)", str(exc.value)).group(1))
    assert 0 < safe < 0.2
    # the suggested dt gets past the step that failed
    st = State(sc.with_overrides(f"run.dt={safe}"))
    advance(st, st.scene, 5)


def test_cli_simulate(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = cli_main(["simulate", str(SCENES / "mechanics.toml"), "--out", str(out),
                   "--set", "tissue.cells=36", "--set", "run.steps=200", "--set", "record.every=100"])
    assert rc == 0
    err = capsys.readouterr().err
    # not a terminal: plain progress lines (no carriage returns), the last one says done
    assert "\r" not in err and "simulate: 200/200 steps, 36 cells" in err and "steps/s" in err
    assert err.strip().splitlines()[-1].endswith("done)")
    tr = em.Trajectory(out)
    assert len(tr) == 3 and (out / "run.json").exists()
    rc = cli_main(["simulate", str(SCENES / "mechanics.toml"), "--out", str(tmp_path / "c2"),
                   "--set", "tissue.cells=lots"])
    assert rc == 2
    assert "wrong type" in capsys.readouterr().err


def test_invariants_checked_during_run(tmp_path):
    sc = _scene(run={"steps": 100})
    st = State(sc)
    st.mesh.pos[:] = np.nan  # corrupt
    with pytest.raises(em.SimulationError, match="invariant"):
        advance(st, sc, 10)


# ---- physics through the driver -----------------------------------------------------

def test_passive_relaxation_never_increases_energy():
    # pure gradient flow: no T1, no node switch (topology changes may raise the energy)
    sc = _scene(tissue={"cells": 64, "lloyd": 1}, topology={"t1_every": 0, "check_every": 0},
                run={"dt": 0.005})
    st = State(sc)
    E = []
    for _ in range(300):
        advance(st, sc, 1)
        E.append(em.energy(st.mesh, st.K, st.A0, st.G, st.P0))
    dE = np.diff(E)
    assert dE.max() <= 1e-12 * E[0]
    assert E[-1] < 0.7 * E[0]


def test_passive_relaxation_with_t1_energy_decreases_except_at_t1():
    sc = _scene(tissue={"cells": 100, "lloyd": 0}, run={"dt": 0.002})
    st = State(sc)
    E = [em.energy(st.mesh, st.K, st.A0, st.G, st.P0)]
    for _ in range(200):
        c0 = st.counters[:2].copy()
        advance(st, sc, 1)
        E.append(em.energy(st.mesh, st.K, st.A0, st.G, st.P0))
        if (st.counters[:2] == c0).all():
            assert E[-1] <= E[-2] * (1 + 1e-12)
    assert st.counters[0] > 0


def test_p0_39_relaxes_to_zero_energy_and_36_stays_rigid():
    res = {}
    for p0 in (3.9, 3.6):
        sc = _scene(tissue={"cells": 64, "lloyd": 2}, mechanics={"p0": p0}, run={"seed": 1})
        st = State(sc)
        advance(st, sc, 30000)
        A, P, _ = em.geometry(st.mesh)
        res[p0] = (em.energy(st.mesh, st.K, st.A0, st.G, st.P0) / 64, float(np.mean(P / np.sqrt(A))))
        em.check_invariants(st.mesh)
    e39, q39 = res[3.9]
    e36, q36 = res[3.6]
    assert e39 < 1e-4 and abs(q39 - 3.9) < 0.01       # floppy: every cell reaches its target
    assert e36 > 5e-3 and 3.78 < q36 < 3.86            # rigid: q stuck above p0, near 3.81


@pytest.mark.parametrize("p0", [3.0, 3.5, 4.0, 4.5, 5.0])
def test_p0_range_runs_clean(p0):
    sc = _scene(mechanics={"p0": p0}, effects={"motility": {"v0": 0.2}},
                topology={"check_every": 10}, run={"steps": 1500})
    st = State(sc)
    advance(st, sc, 1500)
    em.check_invariants(st.mesh)
    assert np.isfinite(st.mesh.pos).all()


def test_high_density_n10():
    sc = _scene(tissue={"cells": 100, "density": 10.0}, mechanics={"A0": 0.1},
                topology={"t1_threshold": 0.0125, "check_every": 10},
                effects={"motility": {"v0": 0.04}}, run={"steps": 2000})
    st = State(sc)
    assert st.mesh.box.prod() == pytest.approx(10.0)
    advance(st, sc, 2000)
    s = em.check_invariants(st.mesh)
    assert s["area_sum"] == pytest.approx(10.0, rel=1e-9)


def test_v0_1_with_noise_and_motile_n400():
    # v0 = 1 (8x the seed's), Dr = 1: runs clean when the area elasticity can hold the
    # cells (K = 5); many T1s, cells move many diameters
    sc = _scene(tissue={"cells": 400}, mechanics={"K": 5.0}, effects={"motility": {"v0": 1.0, "Dr": 1.0}},
                topology={"check_every": 1}, run={"steps": 3000, "dt": 0.01, "guard": 4.0})
    st = State(sc)
    advance(st, sc, 3000)
    em.check_invariants(st.mesh)
    assert len(em.folded_vertices(st.mesh)) <= 2
    assert st.counters[0] > 1000
    assert np.mean(np.sum(st.disp ** 2, 1)) > 1.0


def test_v0_1_with_seed_stiffness_crushes_a_cell_with_a_clear_error():
    # with the seed's K = 1.2 the self-propulsion (|mean v0 p| ~ 0.6 per vertex) beats the
    # area pressure (~ K A0 l / 2 ~ 0.4): a cell is crushed to zero area within a few time
    # units; without T2 extrusion the run must stop, naming the cell
    sc = _scene(tissue={"cells": 400}, effects={"motility": {"v0": 1.0, "Dr": 1.0}},
                topology={"check_every": 1}, run={"steps": 3000, "dt": 0.01, "guard": 4.0, "seed": 5})
    st = State(sc)
    with pytest.raises(em.SimulationError, match=r"cell id \d+ has area .*crushed.*mechanics.K"):
        advance(st, sc, 3000)


def _squeeze(p0):
    sc = _scene(tissue={"cells": 64, "initial": "hexagonal", "noise": 0.05}, mechanics={"p0": p0},
                run={"steps": 4000, "dt": 0.005})
    st = State(sc)
    c = 10
    # preferred area 1e-4, no preferred perimeter: the cell shrinks, loses sides by T1s down
    # to a triangle (never fewer) and is squeezed towards zero area
    st.A0[c] = 1e-4
    st.P0[c] = 0.0
    st.K[c] = 6.0
    st.G[c] = 1.0
    return sc, st, c


def test_cell_squeezed_to_near_zero_area():
    # neighbours under positive line tension (p0 = 3.6) hold the triangle open: it settles
    # at area ~7e-6 with edges ~0.004, far below the T1 threshold (T1 refused: 3 sides)
    sc, st, c = _squeeze(3.6)
    advance(st, sc, 4000)
    em.check_invariants(st.mesh)
    A, P, n = em.geometry(st.mesh)
    assert n[c] == 3
    assert 1e-7 < A[c] < 1e-4
    assert np.isfinite(em.forces(st.mesh, st.K, st.A0, st.G, st.P0)).all()


def test_cell_crushed_by_negative_tension_stops_with_a_clear_error():
    # neighbours with p0 = 3.9 > 3.72 have negative line tension and squeeze the triangle
    # to ~1e-8; at step 300 an Euler step overshoots to -2.3e-8 (marginal: a different T1
    # order keeps it at +1e-7). With no T2 the run stops at the check, naming the cell
    sc, st, c = _squeeze(3.9)
    with pytest.raises(em.SimulationError, match=f"cell id {c} has area"):
        advance(st, sc, 4000)


def test_inverted_cell_stops_the_run_with_a_clear_error():
    # a tiny triangle collapses to a point rather than inverting (above); an inverted cell
    # (made here by mirroring a cell's vertices) must stop the run at the next check,
    # naming a cell, since the model has no T2 extrusion
    sc = _scene(tissue={"cells": 64, "initial": "hexagonal", "noise": 0.05},
                topology={"check_every": 1}, run={"guard": 100.0})
    st = State(sc)
    m = st.mesh
    c = 20
    hs = m.cell_half_edges(c)
    verts = m.he_origin[hs]
    cx = m.pos[verts, 0].mean()
    m.pos[verts, 0] = 2 * cx - m.pos[verts, 0]
    with pytest.raises(em.SimulationError, match=r"cell id \d+ has area -.*T2 extrusion is off"):
        advance(st, sc, 5)


def test_threaded_run_keeps_invariants():
    sc = _scene(run={"threads": 2, "steps": 300}, effects={"motility": {"v0": 0.3}})
    st = State(sc)
    advance(st, sc, 300)
    em.check_invariants(st.mesh)
    st1 = State(sc.with_overrides("run.threads=1"))
    advance(st1, st1.scene, 300)
    # same scene: only the force summation order differs (gather vs scatter)
    assert np.abs(st1.mesh.pos - st.mesh.pos).max() < 1e-6


def test_motile_n400_short_version_of_the_1e5_step_run():
    # benchmarks/bench_model.py runs the full 10^5 steps; here 10^4 with full checks
    sc = _scene(tissue={"cells": 400}, effects={"motility": {"v0": 0.125, "Dr": 0.5}},
                mechanics={"p0": 3.9}, topology={"check_every": 10}, run={"seed": 11})
    st = State(sc)
    for _ in range(10):
        advance(st, sc, 1000)
        em.check_invariants(st.mesh)
    assert np.isfinite(st.mesh.pos).all() and st.counters[0] > 0


def test_substeps_carry_a_run_past_the_guard(tmp_path):
    sc = _scene(run={"dt": 0.05, "steps": 200})
    with pytest.raises(em.StepSizeError, match="substeps"):
        advance(State(sc), sc, 200)
    sc2 = sc.with_overrides("run.substeps=16")
    st = State(sc2)
    advance(st, sc2, 200)
    em.check_invariants(st.mesh)
    assert st.counters[4] > 0          # some steps were split
    # reproducible
    st2 = State(sc2)
    advance(st2, sc2, 200)
    np.testing.assert_array_equal(st.mesh.pos, st2.mesh.pos)


@pytest.mark.parametrize("method,substeps,threads", [("euler", 1, 1), ("euler", 16, 1),
                                                      ("heun", 1, 1), ("euler", 1, 2)])
def test_non_finite_forces_stop_the_run_naming_the_vertex(method, substeps, threads):
    # the guard counts "not (|F|^2 <= limit)", so a NaN force trips it (a running maximum
    # would skip NaN); the run stops before moving, with the vertex named, positions intact
    sc = _scene(run={"method": method, "substeps": substeps, "threads": threads})
    st = State(sc)
    advance(st, sc, 5)
    st.A0[7] = np.nan                   # every vertex of cell 7 gets a NaN force
    before = st.mesh.pos.copy()
    with pytest.raises(em.StepSizeError, match="not finite.*diverged"):
        advance(st, sc, 10)
    np.testing.assert_array_equal(st.mesh.pos, before)
    assert st.step == 5


# ---- resume semantics, failures, interrupts (issue 19) ---------------------------------

def _cli_run(tmp_path, *extra, out="r"):
    return cli_main(["simulate", str(SCENES / "mechanics.toml"), "--out", str(tmp_path / out), "--quiet",
                     "--set", "tissue.cells=36", "--set", "run.steps=400", "--set", "record.every=100",
                     "--set", "record.chunk=2", *extra])


def test_cli_resume_uses_the_recorded_scene_and_refuses_changed_physics(tmp_path, capsys):
    import json

    assert _cli_run(tmp_path) == 0
    out = capsys.readouterr().out
    # a finished run prints a one-line summary
    assert out.count("\n") == 1 and out.startswith("epitool simulate: 400 steps (t = 4), 36 -> 36 cells")
    assert "T2 extrusions" in out and str(tmp_path / "r") in out
    r = tmp_path / "r"
    full = em.Trajectory(r).cells.to_numpy()
    # changed physics: refused in one line, nothing touched
    before = {p.name: p.read_bytes() for p in r.rglob("*") if p.is_file()}
    rc = cli_main(["simulate", "--out", str(r), "--resume", "--set", "mechanics.p0=3.5"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert "mechanics.p0 = 3.5 (the run has 3.9)" in err and "only run.steps" in err
    assert {p.name: p.read_bytes() for p in r.rglob("*") if p.is_file()} == before
    assert "p0 = 3.9" in (r / "scene.toml").read_text()
    # the library refuses it too
    with pytest.raises(InputError, match=r"mechanics.p0 = 3.5 \(the run has 3.9\)"):
        em.simulate(em.Scene.from_toml(r / "scene.toml", overrides=["mechanics.p0=3.5"]), out=r, resume=True)
    # --resume without the original --set: continues the recorded scene (36 cells, 400
    # steps), does not stop early nor rewrite run.steps
    assert cli_main(["simulate", str(SCENES / "mechanics.toml"), "--out", str(r), "--resume", "--quiet"]) == 0
    assert "steps = 400" in (r / "scene.toml").read_text()
    np.testing.assert_array_equal(em.Trajectory(r).cells.to_numpy(), full)
    # extending: run.steps may change; the extended run equals a 600-step run from the start
    assert cli_main(["simulate", "--out", str(r), "--resume", "--quiet", "--set", "run.steps=600"]) == 0
    capsys.readouterr()
    assert _cli_run(tmp_path, "--set", "run.steps=600", out="r600") == 0
    a, b = em.Trajectory(r), em.Trajectory(tmp_path / "r600")
    np.testing.assert_array_equal(a.cells.to_numpy(), b.cells.to_numpy())
    np.testing.assert_array_equal(a.frames.to_numpy(), b.frames.to_numpy())
    # the record states every override: the first run's, then each resume's
    rec = json.loads((r / "run.json").read_text())
    assert rec["overrides"] == ["tissue.cells=36", "run.steps=400", "record.every=100",
                                "record.chunk=2", "run.steps=600"]
    assert [x["set"] for x in rec["resumes"]] == [[], ["run.steps=600"]]
    assert rec["status"] == "finished" and rec["arguments"]["scene"] == str(SCENES / "mechanics.toml")
    # run.steps below the checkpoint is refused
    assert cli_main(["simulate", "--out", str(r), "--resume", "--set", "run.steps=100"]) == 2
    assert "checkpoint is at step 600" in capsys.readouterr().err


def test_cli_failed_run_is_one_line_keeps_its_checkpoint_and_exits_3(tmp_path, capsys):
    import json

    from epitool.commands.simulate import EXIT_FAILED

    # the crushed-cell scene of test_v0_1_with_seed_stiffness_crushes_a_cell_with_a_clear_error
    out = tmp_path / "f"
    rc = cli_main(["simulate", str(SCENES / "motile.toml"), "--out", str(out), "--quiet",
                   "--set", "effects.motility.v0=1.0", "--set", "effects.motility.Dr=1.0",
                   "--set", "topology.check_every=1", "--set", "run.guard=4.0", "--set", "run.seed=5",
                   "--set", "tissue.seed=5", "--set", "run.steps=3000", "--set", "record.every=50",
                   "--set", "record.chunk=1"])
    err = capsys.readouterr().err
    assert rc == EXIT_FAILED == 3
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("epitool simulate: error: ") and "mesh invariant violated at step" in err
    step = int(err.split("mesh invariant violated at step ")[1].split(":")[0])
    with np.load(out / "checkpoint.npz") as z:
        ck = int(z["step"])
    assert 0 < ck <= step and f"checkpoint at step {ck}" in err
    rec = json.loads((out / "run.json").read_text())
    assert rec["status"] == "failed" and rec["checkpoint_step"] == ck
    assert len(em.Trajectory(out).frames) == ck // 50 + 1  # the frames up to the checkpoint


def test_cli_interrupt_says_what_was_saved_and_how_to_resume(tmp_path, capsys, monkeypatch):
    from epitool.commands import simulate as cmd

    def interrupt(self, step, total, cells, rate):
        if step >= 200:  # frame 2 buffered, the last checkpoint at step 100
            raise KeyboardInterrupt

    monkeypatch.setattr(cmd._Progress, "__call__", interrupt)
    out = tmp_path / "i"
    rc = cli_main(["simulate", str(SCENES / "mechanics.toml"), "--out", str(out), "--set", "tissue.cells=36",
                   "--set", "run.steps=400", "--set", "record.every=100", "--set", "record.chunk=2"])
    err = capsys.readouterr().err
    assert rc == 130 and err.count("\n") == 1
    assert "checkpoint at step 100 of 400" in err
    assert f"epitool simulate --resume --out {out}" in err and "no output" not in err
    monkeypatch.undo()
    assert cli_main(["simulate", "--out", str(out), "--resume", "--quiet"]) == 0
    assert _cli_run(tmp_path, out="ref") == 0
    np.testing.assert_array_equal(em.Trajectory(out).cells.to_numpy(),
                                  em.Trajectory(tmp_path / "ref").cells.to_numpy())


def test_polygons_cached_chunk_gives_the_same_outlines_in_any_order(tmp_path):
    """polygons() caches the last chunk it read; any visiting order gives the outlines read
    straight from the chunk file, and the cached arrays cannot be changed by a caller."""
    sc = _scene(effects={"motility": {"v0": 0.3}})
    tr = em.simulate(sc, out=tmp_path / "run")
    order = [8, 0, 4, 5, 1, 8, 3]
    got = {f: tr.polygons(f) for f in order}
    for f in order:
        chunk = sorted((tmp_path / "run" / "frames").glob("chunk_*.npz"))[f // 3]
        with np.load(chunk) as z:
            i = int(np.searchsorted(z["frame"], f))
            cp, pp, xy = z["cell_ptr"], z["poly_ptr"], z["poly_xy"]
            np.testing.assert_array_equal(got[f][0], z["cell:cell_id"][cp[i]:cp[i + 1]])
            for j, p in zip(range(cp[i], cp[i + 1]), got[f][1]):
                np.testing.assert_array_equal(p, xy[pp[j]:pp[j + 1]])
    with pytest.raises(ValueError):
        got[8][1][0][0, 0] = 1.0
    with pytest.raises(KeyError):
        tr.polygons(9)
