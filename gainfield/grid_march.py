"""The NeRF's render-time depth search on its density grid as one compiled loop (numba).

:meth:`gainfield.nerf.Nerf._march_grid` read the grid with ``torch.grid_sample`` 32 samples a
ray at a time, with the temporaries of every chunk (points, reads, cumulative sums): about a
third of a query render's time on 2 cores.  This loop walks each ray once, reads the grid
trilinearly at each sample and stops at the first sample where the opacity passes one half,
or where the ray has left the grid's reach.  It computes what the torch version computes,
in the same order and precision: the points ``o + z d`` and their normalised coordinates in
float32, the trilinear read as ``grid_sample`` (align_corners, zero padding) forms it corner
by corner, the optical depth summed in double within each chunk and carried in float32 from
one chunk to the next as torch's CPU cumulative sum over the chunks does, and the test
``1 - exp(-tau) >= 1/2`` as the float32 threshold on tau at which torch's exp passes it; the
tests compare the two.  Each ray is independent, so the result does not depend on how the rays
are split among threads.  Compiled on first use and cached next to this file.
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np

_ONE = np.float32(1.0)
_TWO = np.float32(2.0)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _read(grid, x, y, z, lo, span, size):
    """The trilinear read of grid (Nz, Ny, Nx) at the world point (x, y, z), as
    ``F.grid_sample(grid, 2 (p - lo) / span - 1, align_corners=True, padding_mode='zeros')``
    forms it: each corner's weight the product of its x, y and z factors in that order,
    added corner by corner in z, y, x order, corners outside the grid skipped."""
    nz, ny, nx = grid.shape
    ix = ((_TWO * (x - lo[0]) / span[0] - _ONE) + _ONE) / _TWO * size[0]
    iy = ((_TWO * (y - lo[1]) / span[1] - _ONE) + _ONE) / _TWO * size[1]
    iz = ((_TWO * (z - lo[2]) / span[2] - _ONE) + _ONE) / _TWO * size[2]
    x0, y0, z0 = int(math.floor(ix)), int(math.floor(iy)), int(math.floor(iz))
    wx = (np.float32(x0 + 1) - ix, ix - np.float32(x0))
    wy = (np.float32(y0 + 1) - iy, iy - np.float32(y0))
    wz = (np.float32(z0 + 1) - iz, iz - np.float32(z0))
    out = np.float32(0.0)
    for cz in range(2):
        k = z0 + cz
        if k < 0 or k >= nz:
            continue
        for cy in range(2):
            j = y0 + cy
            if j < 0 or j >= ny:
                continue
            for cx in range(2):
                i = x0 + cx
                if 0 <= i < nx:
                    out += grid[k, j, i] * (wx[cx] * wy[cy] * wz[cz])
    return out


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def march(grid, lo, hi, o, d, z, deltas, z_exit, guess, chunk, tau_half):
    """Per ray r: the first z[r, k] where 1 - exp(-sum_{j<=k} rho_j deltas[r, j]) >= 1/2,
    rho_j the grid's density at o[r] + z[r, j] d[r], tested as float32(tau) >= ``tau_half``
    (:func:`opacity_half_threshold`); guess[r] where there is none. A ray
    is not read past z_exit[r] (beyond it every read is zero). The optical depth is summed
    as the torch version sums it: in double within each ``chunk`` of samples, carried in
    float32 from one chunk to the next. float32 arrays; grid (Nz, Ny, Nx) spans the box
    [lo, hi] node to node."""
    R, S = z.shape
    nz, ny, nx = grid.shape
    span = (hi - lo).astype(np.float32)
    size = np.array([nx - 1, ny - 1, nz - 1], np.float32)
    out = guess.copy()
    for r in numba.prange(R):
        ox, oy, oz = o[r, 0], o[r, 1], o[r, 2]
        dx, dy, dz = d[r, 0], d[r, 1], d[r, 2]
        acc = 0.0
        for k in range(S):
            zk = z[r, k]
            if zk > z_exit[r]:
                break
            if k % chunk == 0:
                acc = np.float64(np.float32(acc))
            rho = _read(grid, ox + zk * dx, oy + zk * dy, oz + zk * dz, lo, span, size)
            acc += np.float64(rho * deltas[r, k])
            if np.float32(acc) >= tau_half:
                out[r] = zk
                break
    return out


@functools.lru_cache(maxsize=None)
def opacity_half_threshold() -> np.float32:
    """The least float32 optical depth tau for which torch computes 1 - exp(-tau) >= 1/2
    (near ln 2; the test is monotone in tau), so that the loop decides as torch does
    without an exp a sample."""
    import torch

    t = torch.tensor(math.log(2.0), dtype=torch.float32)
    cands = torch.from_numpy((t.numpy().view(np.int32) + np.arange(-64, 65, dtype=np.int32)).view(np.float32))
    ok = (1.0 - torch.exp(-cands)) >= 0.5
    if not ok.any() or ok.all() or not bool((ok[1:] >= ok[:-1]).all()):
        raise RuntimeError("grid_march: 1 - exp(-tau) >= 1/2 is not a threshold near ln 2 in float32")
    return np.float32(cands[int(ok.to(torch.uint8).argmax())])
