"""The tri-plane total variation's gradient as one compiled pass over each plane (numba).

:func:`gainfield.nerf.add_tv_gradient` on the CPU: for a plane P (1, C, H, W) stored channels
last, read as (H, W, C), with gradient G, it adds ``cy`` x d/dP of
sum_(i,j,c) (P[i+1,j,c] - P[i,j,c])^2 and ``cx`` x that along W to G, and returns the two sums
of squares.  Each texel is read with its four neighbours and its gradient written once
(torch's tensor ops pass over the 6.3 M texels of the fine planes about a dozen times, with
8 MB temporaries: 12-28 ms a step against 11 ms, measured on 2 cores; the pass is bound by
memory, and a row-wise vectorised variant was no faster).  Each row's gradient is written by
one thread and its sums kept apart, so the result does not depend on how the rows are split
among threads.  Compiled on first use and cached next to this file.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def tv_gradient(plane, grad, cy, cx):
    """Adds cy d/dP sum (P[i+1] - P[i])^2 (along H) + cx d/dP sum (P[j+1] - P[j])^2 (along W)
    of ``plane`` (H, W, C) to ``grad`` (H, W, C) in place; returns (H, 2) float64 sums of
    squares, row by row."""
    H, W, C = plane.shape
    sums = np.zeros((H, 2))
    two_y = np.float32(2.0 * cy)
    two_x = np.float32(2.0 * cx)
    for i in numba.prange(H):
        sy = 0.0
        sx = 0.0
        for j in range(W):
            for c in range(C):
                v = plane[i, j, c]
                g = np.float32(0.0)
                if i + 1 < H:
                    d = plane[i + 1, j, c] - v
                    sy += d * d
                    g -= two_y * d
                if i > 0:
                    g += two_y * (v - plane[i - 1, j, c])
                if j + 1 < W:
                    d = plane[i, j + 1, c] - v
                    sx += d * d
                    g -= two_x * d
                if j > 0:
                    g += two_x * (v - plane[i, j - 1, c])
                grad[i, j, c] += g
        sums[i, 0] = sy
        sums[i, 1] = sx
    return sums
