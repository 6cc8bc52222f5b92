"""The NeRF's query render (no gradient) on the CPU as one compiled pass a ray (numba).

:meth:`gainfield.nerf.Nerf.render_pixels` rendered a chunk of rays in torch: the sample
depths (:func:`gainfield.nerf.sample_depths`, a sort), every sample's plane features and
density (:mod:`gainfield.plane_sample`), the compositing weights, then the colour branch at
the samples of weight above ``min_weight``, each step writing and reading back an (R, S, ...)
array.  This loop walks each ray once, front to back: it forms the sample depths as
``sample_depths`` does without a generator (the midpoints of ``n_coarse`` strata over
[near, far] merged with those of ``n_surface`` strata in +-band around the guess, or over
[near, far] where there is none), reads the six planes and runs the density layers at each
sample inside the field's box, composites, runs the colour layers (reusing the trunk's
activations) only where the weight passes ``min_weight``, and stops once the transmittance
is below ``min_weight``: every later sample has a smaller weight, so it would add no colour,
and its share of the opacity and the depth is below ``min_weight`` (the render's tolerance).
The depth is the expected one (the weights' mean depth), or with ``median`` the depth of the
first sample at which the accumulated weight reaches one half (inf where it never does): a
surface's depth that a faint floater in front or a wall behind does not pull.
The weights are torch's: alpha = 1 - exp(-rho delta), T the running product of
(1 - alpha + 1e-10), delta the next sample's distance (1 mm after the last) times |d|.
Each ray is independent, so the result does not depend on how the rays are split among
threads.  The tests compare it with :func:`gainfield.nerf.render_rays`.  Compiled on first
use and cached next to this file.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from gainfield.plane_sample import _taps

_ONE = np.float32(1.0)
_TWO = np.float32(2.0)
_ZERO = np.float32(0.0)
_HALF = np.float32(0.5)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _depths(zbuf, guess, near, far, nc, ns, band):
    """zbuf[:nc + ns] = the sorted sample depths of one ray (sample_depths' midpoints)."""
    inc = _ONE / np.float32(nc)
    i = 0
    j = 0
    if ns > 0:
        if guess == guess and abs(guess) != np.inf:
            sa = max(guess - band, near)
            sb = min(guess + band, far)
        else:
            sa = near
            sb = far
        ins = _ONE / np.float32(ns)
    else:
        sa = near
        sb = far
        ins = _ONE
    for k in range(nc + ns):
        zc = near + (far - near) * (np.float32(i) * inc + np.float32(0.5) * inc) if i < nc else np.float32(np.inf)
        zs = sa + (sb - sa) * (np.float32(j) * ins + np.float32(0.5) * ins) if j < ns else np.float32(np.inf)
        if zc <= zs:
            zbuf[k] = zc
            i += 1
        else:
            zbuf[k] = zs
            j += 1


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy", fastmath={"reassoc", "contract"})
def render(planes, channels, lo, hi, o, d, guess, near, far, nc, ns, band,
           trunk_t, trunk_b, dens_w, dens_b, hid_t, hid_b, head_t, head_b, min_variance,
           min_weight, bg, color, rgb, depth, variance, opacity, grid, skip_below, median=False):
    """Composites rays ``o + z d`` (R, 3) each with its depth guess (R,) (inf: none) through
    the field of ``planes`` (a tuple of (H, W, C) arrays, three a level, in the field's
    order) over the box [lo, hi] and its layers (``*_t`` weights transposed): writes rgb
    (R, 3) with the background ``bg`` over the transparent part, the expected depth (R,)
    (``median``: the median depth, see the module's note),
    the composited colour variance (R,) and the opacity (R,).  ``color`` False: no colour
    branch (rgb the background over the transparent part, variance zero).  ``skip_below`` >
    0: a sample in a cell of ``grid`` (Nz, Ny, Nx; the field's density at nodes spanning the
    box) whose eight nodes are all below it is skipped as empty (density zero)."""
    R = o.shape[0]
    S = nc + ns
    F = trunk_t.shape[0]
    H = trunk_t.shape[1]
    C2 = hid_t.shape[1]
    span = hi - lo
    gnz, gny, gnx = grid.shape
    block = 64
    for b in numba.prange((R + block - 1) // block):
        zbuf = np.empty(S, np.float32)
        f = np.empty(F, np.float32)
        a = np.empty(H, np.float32)
        c = np.empty(C2, np.float32)
        out = np.empty(4, np.float32)
        for r in range(b * block, min(R, (b + 1) * block)):
            _depths(zbuf, guess[r], near, far, nc, ns, band)
            dx, dy, dz = d[r, 0], d[r, 1], d[r, 2]
            norm = math.sqrt(dx * dx + dy * dy + dz * dz)
            ux, uy, uz = dx / norm, dy / norm, dz / norm
            T = _ONE
            acc_r = _ZERO
            acc_g = _ZERO
            acc_b = _ZERO
            acc_v = _ZERO
            acc_w = _ZERO
            acc_z = _ZERO
            med = np.float32(np.inf)
            for s in range(S):
                if min_weight > 0 and T < min_weight:
                    break
                z = zbuf[s]
                xn0 = _TWO * ((o[r, 0] + z * dx) - lo[0]) / span[0] - _ONE
                xn1 = _TWO * ((o[r, 1] + z * dy) - lo[1]) / span[1] - _ONE
                xn2 = _TWO * ((o[r, 2] + z * dz) - lo[2]) / span[2] - _ONE
                if abs(xn0) > _ONE or abs(xn1) > _ONE or abs(xn2) > _ONE or xn0 != xn0 \
                        or xn1 != xn1 or xn2 != xn2:
                    continue                     # outside the box: density zero, no weight
                if skip_below > 0:
                    gx = (xn0 + _ONE) * np.float32(0.5) * np.float32(gnx - 1)
                    gy = (xn1 + _ONE) * np.float32(0.5) * np.float32(gny - 1)
                    gz = (xn2 + _ONE) * np.float32(0.5) * np.float32(gnz - 1)
                    i0 = min(int(gx), gnx - 2)
                    j0 = min(int(gy), gny - 2)
                    k0 = min(int(gz), gnz - 2)
                    m = _ZERO
                    for kk in range(2):
                        for jj in range(2):
                            for ii in range(2):
                                m = max(m, grid[k0 + kk, j0 + jj, i0 + ii])
                    if m < skip_below:
                        continue
                for k in range(F):
                    f[k] = _ZERO
                for p in range(len(planes)):
                    plane = planes[p]
                    pair = p % 3
                    u = xn0 if pair < 2 else xn1
                    v = xn1 if pair == 0 else xn2
                    Hp, Wp = plane.shape[0], plane.shape[1]
                    x0, ax0, ax1 = _taps(u, Wp)
                    y0, ay0, ay1 = _taps(v, Hp)
                    x1 = min(x0 + 1, Wp - 1)
                    y1 = min(y0 + 1, Hp - 1)
                    w00, w01 = ay0 * ax0, ay0 * ax1
                    w10, w11 = ay1 * ax0, ay1 * ax1
                    col = channels * (p // 3)
                    if channels == 8:            # the default: a fixed count the compiler unrolls
                        for ch in range(8):
                            f[col + ch] += (plane[y0, x0, ch] * w00 + plane[y0, x1, ch] * w01
                                            + plane[y1, x0, ch] * w10 + plane[y1, x1, ch] * w11)
                    else:
                        for ch in range(channels):
                            f[col + ch] += (plane[y0, x0, ch] * w00 + plane[y0, x1, ch] * w01
                                            + plane[y1, x0, ch] * w10 + plane[y1, x1, ch] * w11)
                for j in range(H):
                    a[j] = trunk_b[j]
                for k in range(F):
                    fk = f[k]
                    for j in range(H):
                        a[j] += trunk_t[k, j] * fk
                sd = dens_b
                for j in range(H):
                    a[j] = max(a[j], _ZERO)
                    sd += dens_w[j] * a[j]
                rho = sd if sd > 20.0 else math.log1p(math.exp(sd))
                delta = (zbuf[s + 1] - z if s + 1 < S else np.float32(1e-3)) * norm
                alpha = _ONE - math.exp(-rho * delta)
                w = alpha * T
                T = T * (_ONE - alpha + np.float32(1e-10))
                if median and acc_w < _HALF and acc_w + w >= _HALF:
                    med = z
                acc_w += w
                acc_z += w * z
                if color and w > min_weight:
                    for j in range(C2):
                        c[j] = hid_b[j]
                    for k in range(H):
                        ak = a[k]
                        if ak == _ZERO:          # a ReLU's zero adds nothing (about half of them)
                            continue
                        for j in range(C2):
                            c[j] += hid_t[k, j] * ak
                    for j in range(C2):
                        c[j] += hid_t[H, j] * ux + hid_t[H + 1, j] * uy + hid_t[H + 2, j] * uz
                    for i in range(4):
                        out[i] = head_b[i]
                    for j in range(C2):
                        cj = max(c[j], _ZERO)
                        for i in range(4):
                            out[i] += head_t[j, i] * cj
                    acc_r += w / (_ONE + math.exp(-out[0]))
                    acc_g += w / (_ONE + math.exp(-out[1]))
                    acc_b += w / (_ONE + math.exp(-out[2]))
                    sv = out[3]
                    acc_v += w * ((sv if sv > 20.0 else math.log1p(math.exp(sv))) + min_variance)
            opacity[r] = acc_w
            depth[r] = med if median else acc_z / max(acc_w, np.float32(1e-6))
            rest = _ONE - acc_w
            rgb[r, 0] = acc_r + rest * bg[0]
            rgb[r, 1] = acc_g + rest * bg[1]
            rgb[r, 2] = acc_b + rest * bg[2]
            variance[r] = acc_v
