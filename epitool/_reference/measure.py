"""Reference twin of :mod:`epitool.measure`: perimeters from OpenCV contour tracing.

A plain reference for the tests (``tests/test_measure.py``) and the benchmarks, written
independently of epitool's numba Moore tracer: the boundary chain comes from
``cv2.findContours`` (Suzuki-Abe border following) and is counted and weighted in Python.
Not part of the public API; slow by design.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

_CODE = {(0, 1): 0, (1, 1): 1, (1, 0): 2, (1, -1): 3, (0, -1): 4, (-1, -1): 5, (-1, 0): 6, (-1, 1): 7}
_TURN = [0.0, math.tan(math.pi / 8), 1.0, math.tan(3 * math.pi / 8), 2.0,
         -math.tan(3 * math.pi / 8), -1.0, -math.tan(math.pi / 8)]


def chain_counts_cv2(mask: np.ndarray):
    """(n_even, n_odd, n_45, turn_sum) of the outer boundary through the first raster pixel.

    Uses ``cv2.findContours`` (Suzuki–Abe border following), orienting the chain clockwise
    on screen like epitool's Moore tracer.
    """
    m = np.pad(mask.astype(np.uint8), 1)
    first = np.argwhere(m)[0]
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = None
    for c in contours:
        yx = c[:, 0, ::-1]
        if np.any(np.all(yx == first, axis=1)):
            pts = yx
            break
    assert pts is not None
    if len(pts) == 1:
        return 0, 0, 0, 0.0
    steps = np.diff(np.vstack([pts, pts[:1]]), axis=0)
    # shoelace in (x, y) with y down: positive = clockwise on screen
    y, x = pts[:, 0].astype(float), pts[:, 1].astype(float)
    area2 = np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    if area2 < 0 or (area2 == 0 and _spur_orientation(steps) < 0):
        steps = -steps[::-1]
    codes = np.array([_CODE[(int(a), int(b))] for a, b in steps])
    turns = (np.roll(codes, -1) - codes) % 8
    n_even = int(np.sum(codes % 2 == 0))
    n_odd = int(np.sum(codes % 2 == 1))
    n45 = int(np.sum((turns == 1) | (turns == 7)))
    return n_even, n_odd, n45, float(sum(_TURN[t] for t in turns))


def _spur_orientation(steps):
    # a zero-area chain (a line of pixels) is the same traversed either way
    return 1


def perimeter_cv2(mask: np.ndarray) -> float:
    ne, no, n45, turn = chain_counts_cv2(mask)
    if ne + no == 0:
        return 4.0
    return ne + math.sqrt(2) * no - 0.1208 * n45 + turn
