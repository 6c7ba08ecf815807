"""epimodel: an active vertex model with mechanochemical feedback (numba).

Simulations are rendered to :class:`epitool.Movie` objects and analysed by the identical
epitool pipeline.
"""

__version__ = "0.1.0"
