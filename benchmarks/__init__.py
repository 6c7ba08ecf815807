"""The benchmark scripts, installed as :mod:`epitool.benchmarks` (see :mod:`epitool.bench`).

Each ``bench_<area>.py`` runs as a script (``python benchmarks/bench_<area>.py [--quick]
[--out DIR]``) or is imported by ``epitool bench``; both expose ``run(quick, out) -> dict``.
"""
