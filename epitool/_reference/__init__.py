"""Plain NumPy reference twins of epitool's numba kernels, for the tests and the benchmarks.

Each module is the twin of one epitool module (:mod:`.measure` of :mod:`epitool.measure`,
:mod:`.spatial` of :mod:`epitool.contacts` and :mod:`epitool.spatial`, :mod:`.dynamics` of
:mod:`epitool.dynamics`, :mod:`.wavelets` of :mod:`epitool.wavelets`), written independently
of the kernels, for clarity rather than speed. The tests check the kernels against them
and the benchmarks time the kernels against them. They ship with the package so that
``epitool bench`` runs from an installed wheel; they are not part of the public API and
nothing in epitool itself imports them.
"""
