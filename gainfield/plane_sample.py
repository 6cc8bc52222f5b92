"""The tri-plane's bilinear reads and their gradient as compiled loops (numba).

:meth:`gainfield.nerf.TriPlaneField.features` reads each plane at the points' coordinate pairs
as ``F.grid_sample(plane, grid, mode='bilinear', padding_mode='border', align_corners=False)``
does, and sums a level's three planes.  On the CPU torch's backward of ``grid_sample`` was a
third of a training step (19 of 72 ms, with the forward and the zeroed gradients 28 ms,
measured on 2 cores): it walks the channels inside each point, each channel's texels a
megabyte from the next.  The planes are stored (1, H, W, C), a texel's channels side by side,
and read here as (H, W, C): the forward walks the points (each writes its own row of
features), the backward splits the rows into bands (each band's texels written by one
thread, the points in their order), so neither result depends on how the work is split
among threads, and one seed gives one model.  The six planes' reads and gradients take ~13
ms of a 53 ms step.  The taps and weights are those of ``grid_sample``: pixel coordinate
((u + 1) W - 1) / 2 clipped to [0, W - 1] (border padding), its floor and the next texel (a
tap beyond the last texel has weight zero).  The tests compare values and gradients with
torch's.  Compiled on first use and cached next to this file.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_ONE = np.float32(1.0)
_HALF = np.float32(0.5)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _taps(u, size):
    """grid_sample's (align_corners=False, border) first tap and its two weights along one
    axis of ``size`` texels for the normalised coordinate ``u``."""
    p = ((u + _ONE) * np.float32(size) - _ONE) * _HALF
    if p < 0 or p != p:       # NaN reads the first texel, as clipping does in torch
        p = np.float32(0.0)
    elif p > size - 1:
        p = np.float32(size - 1)
    i0 = int(math.floor(p))
    w1 = p - np.float32(i0)
    return i0, _ONE - w1, w1


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def forward(plane, u, v, out, col, accumulate):
    """out[:, col:col + C] (+)= the bilinear read of ``plane`` (H, W, C) at (u, v) (N,) each,
    u along W and v along H; ``accumulate`` False overwrites."""
    H, W, C = plane.shape
    for n in numba.prange(len(u)):
        x0, ax0, ax1 = _taps(u[n], W)
        y0, ay0, ay1 = _taps(v[n], H)
        x1 = min(x0 + 1, W - 1)
        y1 = min(y0 + 1, H - 1)
        w00, w01 = ay0 * ax0, ay0 * ax1
        w10, w11 = ay1 * ax0, ay1 * ax1
        for c in range(C):
            s = (plane[y0, x0, c] * w00 + plane[y0, x1, c] * w01
                 + plane[y1, x0, c] * w10 + plane[y1, x1, c] * w11)
            if accumulate:
                out[n, col + c] += s
            else:
                out[n, col + c] = s


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _spread(grad_out, n, col, grad_plane, y, x0, x1, wy, ax0, ax1):
    """Adds grad_out[n, col:col + C] x the weights of texels (y, x0) and (y, x1) of one row."""
    C = grad_plane.shape[2]
    w0 = wy * ax0
    w1 = wy * ax1
    for c in range(C):
        g = grad_out[n, col + c]
        grad_plane[y, x0, c] += g * w0
        if x1 != x0:
            grad_plane[y, x1, c] += g * w1


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def backward(grad_out, col, u, v, grad_plane, bands):
    """grad_plane (H, W, C) += d/dplane of sum(grad_out[:, col:col + C] * forward(...)):
    each point's output gradient spread over its four taps with their weights.  The rows are
    split into ``bands`` bands; each band's texels are written by one thread, the points in
    their order (a tap beyond the last texel, of weight zero, is skipped)."""
    H, W, C = grad_plane.shape
    for b in numba.prange(bands):
        lo = b * H // bands
        hi = (b + 1) * H // bands
        for n in range(len(u)):
            y0, ay0, ay1 = _taps(v[n], H)
            y1 = y0 + 1 if ay1 > 0 else y0
            in0 = lo <= y0 < hi
            in1 = y1 != y0 and lo <= y1 < hi
            if not (in0 or in1):
                continue
            x0, ax0, ax1 = _taps(u[n], W)
            x1 = x0 + 1 if ax1 > 0 else x0
            if in0:
                _spread(grad_out, n, col, grad_plane, y0, x0, x1, ay0, ax0, ax1)
            if in1:
                _spread(grad_out, n, col, grad_plane, y1, x0, x1, ay1, ax0, ax1)


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy", fastmath={"reassoc", "contract"})
def trunk_density(features, weight_t, bias, head, head_bias, out):
    """out (N,) = softplus(head . relu(weight_t.T @ f + bias) + head_bias) for each row f of
    ``features`` (N, F), ``weight_t`` (F, H) the trunk's weight transposed: the field's
    density from its features without the (N, H) activations that torch's layers write and
    read back (queries only; torch's softplus: the identity above 20).  Rows in blocks, one
    block's activations a thread's scratch (each row's result its own: no dependence on the
    split)."""
    N, F = features.shape
    H = weight_t.shape[1]
    block = 256
    for b in numba.prange((N + block - 1) // block):
        a = np.empty(H, np.float32)
        for n in range(b * block, min(N, (b + 1) * block)):
            for j in range(H):
                a[j] = bias[j]
            for k in range(F):
                f = features[n, k]
                for j in range(H):
                    a[j] += weight_t[k, j] * f
            s = head_bias
            for j in range(H):
                s += head[j] * max(a[j], np.float32(0.0))
            out[n] = s if s > 20.0 else math.log1p(math.exp(s))


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy", fastmath={"reassoc", "contract"})
def trunk_color(features, dirs, trunk_t, trunk_b, hidden_t, hidden_b, head_t, head_b, min_variance,
                rgb, variance):
    """The colour branch from the plane features: for each row f of ``features`` (N, F) with
    unit direction d (N, 3), h = relu(trunk_t.T f + trunk_b), c = relu(hidden_t.T [h, d] +
    hidden_b), o = head_t.T c + head_b: rgb (N, 3) = sigmoid(o[:3]) and variance (N,) =
    softplus(o[3]) + ``min_variance`` (``*_t`` the layers' weights transposed), the
    activations a thread's scratch, never stored."""
    N, F = features.shape
    H = trunk_t.shape[1]
    C = hidden_t.shape[1]
    block = 256
    for b in numba.prange((N + block - 1) // block):
        h = np.empty(H, np.float32)
        c = np.empty(C, np.float32)
        o = np.empty(4, np.float32)
        for n in range(b * block, min(N, (b + 1) * block)):
            for j in range(H):
                h[j] = trunk_b[j]
            for k in range(F):
                f = features[n, k]
                for j in range(H):
                    h[j] += trunk_t[k, j] * f
            for j in range(C):
                c[j] = hidden_b[j]
            for k in range(H):
                hk = max(h[k], np.float32(0.0))
                for j in range(C):
                    c[j] += hidden_t[k, j] * hk
            for k in range(3):
                dk = dirs[n, k]
                for j in range(C):
                    c[j] += hidden_t[H + k, j] * dk
            for i in range(4):
                o[i] = head_b[i]
            for j in range(C):
                cj = max(c[j], np.float32(0.0))
                for i in range(4):
                    o[i] += head_t[j, i] * cj
            for i in range(3):
                rgb[n, i] = 1.0 / (1.0 + math.exp(-o[i]))
            s = o[3]
            variance[n] = (s if s > 20.0 else math.log1p(math.exp(s))) + min_variance
