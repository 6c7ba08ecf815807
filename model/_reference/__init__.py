"""Plain NumPy reference twins of epimodel's numba kernels, for the tests and the benchmarks.

:mod:`.kernels` is the twin of :mod:`epimodel.kernels` (geometry, energy, forces; and the
same mesh as a tyssue sheet, the peer of the speed benchmark), :mod:`.effects` the twin of
the effect kernels of :mod:`epimodel.feedback` and :mod:`epimodel.division`. Written
independently of the kernels, for clarity rather than speed. They ship with the package so
that ``epitool bench`` runs from an installed wheel; they are not part of the public API and
nothing in epimodel itself imports them.
"""
