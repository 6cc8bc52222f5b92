"""The tri-plane total variation's gradient as one compiled pass over each plane (numba).

:func:`gainfield.nerf.add_tv_gradient` on the CPU: for a plane P (C, H, W) with gradient G it
adds ``cy`` x d/dP of sum_(c,i,j) (P[c,i+1,j] - P[c,i,j])^2 and ``cx`` x that along W to G, and
returns the two sums of squares.  Each texel is read with its four neighbours and its gradient
written once (torch's tensor ops pass over the 6.3 M texels of the fine planes about a dozen
times, with 8 MB temporaries: 12-28 ms a step against 11 ms, measured on 2 cores; the pass is
bound by memory, and a row-wise vectorised variant was no faster).  The channels are independent, so they are split among
threads and the result does not depend on how.  Compiled on first use and cached next to
this file.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def tv_gradient(plane, grad, cy, cx):
    """Adds cy d/dP sum (P[i+1] - P[i])^2 (along H) + cx d/dP sum (P[j+1] - P[j])^2 (along W)
    of ``plane`` (C, H, W) to ``grad`` in place; returns (C, 2) float64 sums of squares."""
    C, H, W = plane.shape
    sums = np.zeros((C, 2))
    two_y = np.float32(2.0 * cy)
    two_x = np.float32(2.0 * cx)
    for c in numba.prange(C):
        sy = 0.0
        sx = 0.0
        for i in range(H):
            for j in range(W):
                v = plane[c, i, j]
                g = np.float32(0.0)
                if i + 1 < H:
                    d = plane[c, i + 1, j] - v
                    sy += d * d
                    g -= two_y * d
                if i > 0:
                    g += two_y * (v - plane[c, i - 1, j])
                if j + 1 < W:
                    d = plane[c, i, j + 1] - v
                    sx += d * d
                    g -= two_x * d
                if j > 0:
                    g += two_x * (v - plane[c, i, j - 1])
                grad[c, i, j] += g
        sums[c, 0] = sy
        sums[c, 1] = sx
    return sums
