"""Truncated signed distance volume, occupancy map and the queries the planner needs.

Numpy (no Drake); the fusion of a frame is one compiled loop (:mod:`gainfield.tsdf_kernel`).  A :class:`TsdfVolume` covers an axis-aligned box with cubic voxels
of ``voxel_size``; voxel (i, j, k) has its centre at ``origin + (i, j, k) * voxel_size``.

Per voxel it stores only what is needed: the TSDF normalised by the truncation distance
(float32, in [-1, 1]; voxels without surface evidence read +1), the fusion weight
(float32: the summed confidence of the observations within the truncation band of a
surface) and the observation count (uint16: frames that saw the voxel at all, surface or
free space).  That is 10 bytes a voxel: memory grows as volume / voxel_size^3, e.g.
10 x 10 x 4 m at 0.1 m is 0.4 M voxels (4 MB), at 2 cm 50 M voxels (500 MB).  Integration
visits the voxel block of the camera's frustum only, one voxel at a time, without
temporaries.

Projective fusion (KinectFusion-style): each voxel centre in the frustum is projected into
the depth image; the signed distance is the point-to-plane distance n . (V - P) from the
voxel centre V to the plane of the observed point P with the normal n estimated from the
depth image (plain projective depth - z where no normal can be estimated: silhouettes,
grazing surfaces), kept within the truncation band and averaged with the confidence
cos^2 of the angle between the pixel ray and the normal (0.05 without a normal): a
grazing view's tangent-plane distance is poor on curved surfaces and frontal views
dominate.  Space seen in front of a surface
(beyond the truncation band) and along pixels with no return (+inf) or a return beyond
the far range ``d_far`` (up to ``d_far``) is *observed free*: it raises the observation
count but does not average +1 into a voxel that has surface evidence, so free-space rays
grazing a silhouette do not erode it.  A ray that hit a surface more than two truncations
behind a voxel carves it: +1 averaged with confidence ``carve_confidence``, which clears
the truncation band behind thin structures that other views see past.  Pixels closer than
``d_near`` (or 0) are ignored.

Occupancy: UNOBSERVED (never observed), OCCUPIED (surface evidence with sdf < half a
voxel: the surface and the truncation band behind it), EMPTY (observed, not occupied).

Free space for the vehicle's centre (:meth:`TsdfVolume.free_at` at an inflation radius r):
EMPTY, farther than r from every OCCUPIED voxel and farther than min(r,
``unobserved_inflation``) from every UNOBSERVED one.  Unobserved space may hold a surface
anywhere in its voxel: the default (:func:`unobserved_inflation`) is the body radius plus
one voxel.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import ndimage

from gainfield.camera import CameraModel

UNOBSERVED, EMPTY, OCCUPIED = 0, 1, 2


@dataclasses.dataclass
class ViewCostConfig:
    """Coefficients of the TSDF view cost (higher = the view has more left to see).

    ``kind="reference"`` (the EVPP code): a ray that hits nothing scores
    ``lambda_u * unobserved_fraction``; a ray that hits a surface at depth d scores
    ``1 / (1 + lambda_o * d * N_obs)`` with N_obs the hit voxel's observation count.
    ``kind="paper"`` (the formula commented out of the paper): no hit scores
    ``min(1, lambda_u * unobserved_fraction^2)``, a hit ``1 / (1 + lambda_o * d^2 * N_obs)``.
    """

    kind: str = "reference"
    lambda_u: float = 0.2
    lambda_o: float = 0.1
    num_rays: int = 500

    def __post_init__(self):
        if self.kind not in ("reference", "paper"):
            raise ValueError(f"ViewCostConfig.kind must be 'reference' or 'paper', got '{self.kind}'")


@dataclasses.dataclass
class RayCast:
    """Result of casting rays from one camera pose through the occupancy map.

    depth: (R,) z-depth of the first occupied voxel (inf if none within range).
    unobserved: (R,) voxels passed that were unobserved (before the hit).
    passed: (R,) voxels passed inside the volume (before the hit).
    hit_count: (R,) observation count of the hit voxel (0 if no hit).
    """

    depth: np.ndarray
    unobserved: np.ndarray
    passed: np.ndarray
    hit_count: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.depth)


class TsdfVolume:
    def __init__(self, lo, hi, voxel_size: float, truncation: float | None = None,
                 d_near: float = 0.5, d_far: float = 6.0,
                 point_to_plane: bool = True, carve_confidence: float = 0.3,
                 camera_free_radius: float = 0.0, unobserved_inflation: float = 0.0):
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        if voxel_size <= 0:
            raise ValueError(f"voxel_size must be positive, got {voxel_size}")
        if np.any(hi <= lo):
            raise ValueError(f"volume bounds must have hi > lo, got {lo} .. {hi}")
        self.voxel_size = float(voxel_size)
        self.truncation = float(truncation if truncation is not None else 5 * voxel_size)
        self.d_near, self.d_far = float(d_near), float(d_far)
        self.dims = np.maximum(1, np.ceil((hi - lo) / voxel_size).astype(int))
        self.origin = lo + 0.5 * voxel_size  # centre of voxel (0, 0, 0)
        self.point_to_plane = bool(point_to_plane)
        self.carve_confidence = float(carve_confidence)
        self.camera_free_radius = float(camera_free_radius)
        if unobserved_inflation < 0:
            raise ValueError(f"unobserved_inflation must be >= 0 m, got {unobserved_inflation}")
        self.unobserved_inflation = float(unobserved_inflation)
        self.tsdf = np.ones(tuple(self.dims), dtype=np.float32)
        self.weight = np.zeros(tuple(self.dims), dtype=np.float32)
        self.count = np.zeros(tuple(self.dims), dtype=np.uint16)
        self.version = 0
        self._state_cache: tuple[int, np.ndarray] | None = None
        self._inflated_cache: dict = {}
        self._distance_cache: tuple | None = None

    # -- geometry of the grid -------------------------------------------------------------
    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = self.origin - 0.5 * self.voxel_size
        return lo, lo + self.dims * self.voxel_size

    def nbytes(self) -> int:
        return self.tsdf.nbytes + self.weight.nbytes + self.count.nbytes

    def index_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Voxel indices (N, 3) of points and whether each lies inside the volume."""
        idx = np.floor((np.asarray(points, float) - (self.origin - 0.5 * self.voxel_size))
                       / self.voxel_size).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self.dims), axis=-1)
        return idx, inside

    def centers(self, idx: np.ndarray) -> np.ndarray:
        return self.origin + np.asarray(idx) * self.voxel_size

    # -- fusion -----------------------------------------------------------------------------
    def depth_to_fuse(self, depth: np.ndarray) -> np.ndarray:
        """A float32 copy of a depth image as fusion reads it: invalid or nearer than
        ``d_near`` is NaN (skipped); no return or beyond ``d_far`` is +inf (clears space up
        to d_far, no surface)."""
        d = np.asarray(depth, np.float32).copy()
        d[~np.isfinite(d) | (d > self.d_far)] = np.inf
        d[(d < self.d_near) | np.isnan(depth)] = np.nan
        return d

    def integrate(self, depth: np.ndarray, camera: CameraModel, X_WC: np.ndarray) -> None:
        """Fuses one depth image (H, W) taken by ``camera`` at pose X_WC (4 x 4)."""
        depth = np.asarray(depth, np.float32)
        if depth.shape != (camera.height, camera.width):
            raise ValueError(f"depth image {depth.shape} does not match the camera "
                             f"{camera.height} x {camera.width}")
        R, t = np.asarray(X_WC[:3, :3], float), np.asarray(X_WC[:3, 3], float)
        d = self.depth_to_fuse(depth)
        if self.camera_free_radius > 0:
            self.mark_free(t, self.camera_free_radius)
        block = self._frustum_block(camera, R, t)
        if block is None:
            return
        (i0, i1), (j0, j1), (k0, k1) = block
        from gainfield.tsdf_kernel import fuse_frame

        fuse_frame(self.tsdf, self.weight, self.count, d, self.origin.astype(np.float32),
                   np.float32(self.voxel_size), (int(i0), int(i1), int(j0), int(j1), int(k0), int(k1)),
                   t.astype(np.float32), np.ascontiguousarray(R, np.float32), np.float32(camera.focal),
                   np.float32(camera.cx), np.float32(camera.cy), np.float32(self.truncation),
                   np.float32(self.d_far), np.float32(self.carve_confidence), self.point_to_plane)
        self.version += 1

    def mark_free(self, center, radius: float) -> None:
        """Marks the voxels within ``radius`` of ``center`` observed (free space: the
        vehicle's body is there), except those with surface evidence.  The camera sees
        forward only; without this the voxel the vehicle is in would stay unobserved, and a
        planner that treats unobserved space as blocked could not leave its own position.
        The radius must not exceed what is known free (:func:`camera_free_radius`): the
        space around the body that no frame saw may hold a surface."""
        c = np.asarray(center, float)
        lo, _ = self.index_of((c - radius)[None])
        hi, _ = self.index_of((c + radius)[None])
        lo = np.clip(lo[0], 0, self.dims - 1)
        hi = np.clip(hi[0], 0, self.dims - 1)
        sl = tuple(slice(a, b + 1) for a, b in zip(lo, hi))
        grids = np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(lo, hi)], indexing="ij")
        d2 = sum((self.origin[k] + self.voxel_size * grids[k] - c[k]) ** 2 for k in range(3))
        inside = (d2 <= radius**2) & (self.weight[sl] == 0) & (self.count[sl] == 0)
        self.count[sl][inside] = 1

    def _frustum_block(self, camera: CameraModel, R, t):
        """Voxel index ranges of the box around the camera frustum out to d_far."""
        w, h = camera.width, camera.height
        corners = camera.pixel_rays(np.array([-0.5, w - 0.5, w - 0.5, -0.5]),
                                    np.array([-0.5, -0.5, h - 0.5, h - 0.5])) * self.d_far
        pts = np.vstack([t, corners @ R.T + t])
        lo_idx, _ = self.index_of(pts.min(axis=0))
        hi_idx, _ = self.index_of(pts.max(axis=0))
        lo_idx = np.clip(lo_idx - 1, 0, self.dims)
        hi_idx = np.clip(hi_idx + 2, 0, self.dims)
        if np.any(hi_idx <= lo_idx):
            return None
        return tuple((int(a), int(b)) for a, b in zip(lo_idx, hi_idx))

    # -- occupancy -----------------------------------------------------------------------
    def states(self) -> np.ndarray:
        """The occupancy grid (uint8: UNOBSERVED / EMPTY / OCCUPIED), cached per version."""
        if self._state_cache is not None and self._state_cache[0] == self.version:
            return self._state_cache[1]
        observed = self.count > 0
        occupied = (self.weight > 0) & (self.tsdf.astype(np.float32) * self.truncation
                                        < 0.5 * self.voxel_size)
        grid = np.where(occupied, OCCUPIED, np.where(observed, EMPTY, UNOBSERVED)).astype(np.uint8)
        self._state_cache = (self.version, grid)
        return grid

    def distances(self) -> tuple[np.ndarray, np.ndarray]:
        """(distance to the nearest OCCUPIED voxel, to the nearest UNOBSERVED one) for
        each voxel centre, in metres between centres (inf where there is none); cached
        per version."""
        if self._distance_cache is not None and self._distance_cache[0] == self.version:
            return self._distance_cache[1]
        grid = self.states()
        out = []
        for state in (OCCUPIED, UNOBSERVED):
            mask = grid == state
            out.append(ndimage.distance_transform_edt(~mask, sampling=self.voxel_size)
                       if mask.any() else np.full(mask.shape, np.inf))
        self._distance_cache = (self.version, tuple(out))
        return self._distance_cache[1]

    def margins(self, radius: float, unobserved_blocked: bool = True,
                points: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per voxel (or, given ``points`` (N, 3), at each point's voxel; -inf outside the
        volume), how far (m) its centre lies outside each part of the space blocked at
        inflation ``radius``: (the distance to occupied space less ``radius``, the distance
        to unobserved space less min(``radius``, ``unobserved_inflation``)); the second is
        +inf where unobserved space is not inflated (``unobserved_blocked`` off, radius 0
        or ``unobserved_inflation`` 0).  Either <= 0: blocked."""
        d_occ, d_unobs = self.distances()
        if points is not None:
            idx, inside = self.index_of(np.atleast_2d(np.asarray(points, float)))
            i = tuple(np.clip(idx, 0, self.dims - 1).T)
            d_occ = np.where(inside, d_occ[i], -np.inf)
            d_unobs = np.where(inside, d_unobs[i], -np.inf)
        if unobserved_blocked and self.unobserved_inflation > 0 and radius > 0:
            m_unobs = d_unobs - min(radius, self.unobserved_inflation)
        else:
            m_unobs = np.full(d_unobs.shape, np.inf)
        return d_occ - radius, m_unobs

    def clearance_margin(self, radius: float, unobserved_blocked: bool = True) -> np.ndarray:
        """The smaller of :meth:`margins`: <= 0 where the vehicle's centre is blocked."""
        return np.minimum(*self.margins(radius, unobserved_blocked))

    def inflated(self, radius: float, unobserved_blocked: bool = True) -> np.ndarray:
        """Boolean grid of the voxels where the vehicle's centre must not go at inflation
        ``radius``: within ``radius`` (a ball) of an occupied voxel or (with
        ``unobserved_blocked``) within min(``radius``, ``unobserved_inflation``) of an
        unobserved one.  Radius 0: the occupied voxels alone."""
        key = (round(radius, 9), bool(unobserved_blocked), self.version)
        if key in self._inflated_cache:
            return self._inflated_cache[key]
        if radius <= 0:
            out = self.states() == OCCUPIED
        else:
            out = self.clearance_margin(radius, unobserved_blocked) <= 1e-9
        self._inflated_cache = {key: out}
        return out

    def state_at(self, points: np.ndarray) -> np.ndarray:
        """State of the voxel holding each point (N,); outside the volume: UNOBSERVED."""
        pts = np.atleast_2d(np.asarray(points, float))
        idx, inside = self.index_of(pts)
        out = np.full(len(pts), UNOBSERVED, np.uint8)
        g = self.states()
        i = idx[inside]
        out[inside] = g[i[:, 0], i[:, 1], i[:, 2]]
        return out

    def free_at(self, points: np.ndarray, radius: float = 0.0,
                unobserved_blocked: bool = True) -> np.ndarray:
        """True where a point is EMPTY and outside the space :meth:`inflated` blocks at
        ``radius`` (points outside the volume are never free).  ``unobserved_blocked``
        off: unobserved space counts as free and is not inflated."""
        pts = np.atleast_2d(np.asarray(points, float))
        idx, inside = self.index_of(pts)
        out = np.zeros(len(pts), bool)
        i = idx[inside]
        blocked = self.inflated(radius, unobserved_blocked)
        ok = ~blocked[i[:, 0], i[:, 1], i[:, 2]]
        if unobserved_blocked:
            ok &= self.states()[i[:, 0], i[:, 1], i[:, 2]] == EMPTY
        out[inside] = ok
        return out

    def segments_free(self, p0: np.ndarray, p1: np.ndarray, radius: float = 0.0,
                      unobserved_blocked: bool = True) -> np.ndarray:
        """For each segment p0[k] -> p1[k] (N, 3), True when every point on it is free.

        The segment is sampled every half voxel (both ends included), so no voxel it
        crosses is skipped by more than a corner.
        """
        p0 = np.atleast_2d(np.asarray(p0, float))
        p1 = np.atleast_2d(np.asarray(p1, float))
        length = np.linalg.norm(p1 - p0, axis=1)
        n = int(max(2, np.ceil(length.max(initial=0.0) / (0.5 * self.voxel_size)) + 1))
        s = np.linspace(0.0, 1.0, n)
        pts = p0[:, None, :] + s[None, :, None] * (p1 - p0)[:, None, :]
        free = self.free_at(pts.reshape(-1, 3), radius, unobserved_blocked).reshape(len(p0), n)
        return free.all(axis=1)

    # -- ray casting -------------------------------------------------------------------------
    def cast_rays(self, X_WC: np.ndarray, rays_C: np.ndarray, max_range: float | None = None,
                  step: float | None = None) -> RayCast:
        """Casts rays (R, 3) given in the camera frame from pose X_WC through the map.

        Steps of ``step`` (default one voxel) along each ray out to ``max_range`` (default
        d_far) metres of range; the first OCCUPIED sample is the hit.
        """
        rc = self.cast_rays_batch(np.asarray(X_WC, float)[None], rays_C, max_range, step)
        return RayCast(rc.depth[0], rc.unobserved[0], rc.passed[0], rc.hit_count[0])

    def cast_rays_batch(self, X_WCs: np.ndarray, rays_C: np.ndarray, max_range: float | None = None,
                        step: float | None = None, refine: bool = True) -> RayCast:
        """``cast_rays`` for many poses (V, 4, 4) at once (one compiled march,
        gainfield.tsdf_kernel.march_rays); the RayCast's arrays are (V, R).  ``refine``
        off: hit depths stay at the sample (one voxel step), as the reference's view cost."""
        from gainfield.tsdf_kernel import march_rays

        step = step or self.voxel_size
        max_range = max_range or self.d_far
        X = np.asarray(X_WCs, float).reshape(-1, 4, 4)
        rays = np.asarray(rays_C, float)
        norms = np.linalg.norm(rays, axis=1)
        unit = rays / norms[:, None]
        dirs_W = np.einsum("rj,vij->vri", unit, X[:, :3, :3])        # (V, R, 3)
        n_steps = int(max_range / step)
        ts = np.arange(1, n_steps + 1) * step
        origins = np.ascontiguousarray(X[:, :3, 3])
        first, unobserved, passed, counts = march_rays(
            self.states(), self.count, self.origin - 0.5 * self.voxel_size, self.voxel_size,
            origins, np.ascontiguousarray(dirs_W), step, n_steps, OCCUPIED, UNOBSERVED)
        hit = first < n_steps
        rng = np.where(hit, ts[np.minimum(first, n_steps - 1)], np.inf) if n_steps else \
            np.full(first.shape, np.inf)
        V, R = first.shape
        flat_origin = np.repeat(origins, R, axis=0)
        if refine:
            rng = self._refine_hits(flat_origin, dirs_W.reshape(-1, 3), ts, first.ravel(), hit.ravel(),
                                    rng.ravel()).reshape(V, R)
        z_over_range = rays[:, 2] / norms  # z-depth per metre of range
        depth = rng * z_over_range[None, :]
        return RayCast(depth, unobserved, passed, np.where(hit, counts, 0))

    def trilinear_tsdf(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Trilinearly interpolated signed distance (metres) at points, and whether all 8
        neighbouring voxels have surface evidence."""
        g = (np.asarray(points, float) - self.origin) / self.voxel_size
        i0 = np.floor(g).astype(np.int64)
        f = g - i0
        val = np.zeros(len(g))
        ok = np.ones(len(g), bool)
        for corner in range(8):
            off = np.array([(corner >> 2) & 1, (corner >> 1) & 1, corner & 1])
            idx = i0 + off
            inside = np.all((idx >= 0) & (idx < self.dims), axis=1)
            idx = np.clip(idx, 0, self.dims - 1)
            w = np.prod(np.where(off == 1, f, 1.0 - f), axis=1)
            val += w * self.tsdf[idx[:, 0], idx[:, 1], idx[:, 2]].astype(float)
            ok &= inside & (self.weight[idx[:, 0], idx[:, 1], idx[:, 2]] > 0)
        return val * self.truncation, ok

    def _refine_hits(self, origin, dirs_W, ts, first, hit, rng):
        """Moves each hit to the zero crossing of the trilinear TSDF between the last
        free sample and the first occupied one (sub-voxel depth, as KinectFusion's ray
        casting does); hits whose bracket has no usable crossing keep the coarse range."""
        k = np.flatnonzero(hit & (first > 0))
        if k.size == 0:
            return rng
        t1 = ts[first[k]]
        t0 = ts[first[k] - 1]
        # Search a little further: the first occupied voxel can lie half a voxel before
        # the surface, so bracket [t0, t1 + voxel].
        t1 = t1 + self.voxel_size
        o = origin[k] if np.ndim(origin) == 2 else origin
        p0 = o + dirs_W[k] * t0[:, None]
        p1 = o + dirs_W[k] * t1[:, None]
        s0, ok0 = self.trilinear_tsdf(p0)
        s1, ok1 = self.trilinear_tsdf(p1)
        good = ok0 & ok1 & (s0 > 0) & (s1 < 0)
        t = t0 + (t1 - t0) * s0 / np.where(good, s0 - s1, 1.0)
        out = rng.copy()
        out[k[good]] = t[good]
        return out

    @staticmethod
    def view_rays(camera: CameraModel, num_rays: int, seed: int = 0) -> np.ndarray:
        """``num_rays`` pixel rays (camera frame) on a seeded uniform sample of pixels."""
        rng = np.random.default_rng(seed)
        u = rng.uniform(-0.5, camera.width - 0.5, num_rays)
        v = rng.uniform(-0.5, camera.height - 0.5, num_rays)
        return camera.pixel_rays(u, v)

    def view_depth(self, X_WC: np.ndarray, rays_C: np.ndarray) -> float:
        """The mean view depth d_v: mean z-depth of the rays whose hit lies in
        [d_near, d_far] (the paper's S_r); NaN when no ray qualifies."""
        rc = self.cast_rays(X_WC, rays_C)
        ok = rc.hit & (rc.depth >= self.d_near) & (rc.depth <= self.d_far)
        return float(rc.depth[ok].mean()) if ok.any() else float("nan")

    def view_cost(self, X_WC: np.ndarray, rays_C: np.ndarray,
                  params: ViewCostConfig = ViewCostConfig()) -> tuple[float, float]:
        """(TSDF view cost, mean view depth d_v) of one view; see :class:`ViewCostConfig`."""
        cost, d_v = self.view_costs(np.asarray(X_WC, float)[None], rays_C, params)
        return float(cost[0]), float(d_v[0])

    def view_costs(self, X_WCs: np.ndarray, rays_C: np.ndarray,
                   params: ViewCostConfig = ViewCostConfig()) -> tuple[np.ndarray, np.ndarray]:
        """``view_cost`` of many views (V, 4, 4) in one batch: (costs (V,), d_v (V,)).  The
        hit depths are the samples' (one voxel step), as in the reference code's cost."""
        rc = self.cast_rays_batch(X_WCs, rays_C, refine=False)
        frac = np.where(rc.passed > 0, rc.unobserved / np.maximum(rc.passed, 1), 0.0)
        d = np.where(rc.hit, rc.depth, 0.0)
        if params.kind == "reference":
            miss = params.lambda_u * frac
            hit = 1.0 / (1.0 + params.lambda_o * d * rc.hit_count)
        else:
            miss = np.minimum(1.0, params.lambda_u * frac**2)
            hit = 1.0 / (1.0 + params.lambda_o * d**2 * rc.hit_count)
        score = np.where(rc.hit, hit, miss)
        ok = rc.hit & (rc.depth >= self.d_near) & (rc.depth <= self.d_far)
        n = ok.sum(axis=1)
        d_v = np.where(n > 0, np.where(ok, rc.depth, 0.0).sum(axis=1) / np.maximum(n, 1), np.nan)
        return score.mean(axis=1), d_v

    # -- surface -----------------------------------------------------------------------------
    def mesh(self, min_weight: float = 0.5):
        """Marching-cubes surface (trimesh) of the TSDF, in the world frame.

        Only cubes whose 8 corners all have surface evidence of at least ``min_weight``
        (about half a frontal observation) are meshed, so the edge of the truncation band
        behind a surface, next to unobserved space, makes no false surface, and neither
        do voxels seen only at grazing angles.
        """
        import trimesh
        from skimage import measure

        obs = self.weight >= min_weight
        cube = obs[:-1, :-1, :-1] & obs[1:, :-1, :-1] & obs[:-1, 1:, :-1] & obs[:-1, :-1, 1:] \
            & obs[1:, 1:, :-1] & obs[1:, :-1, 1:] & obs[:-1, 1:, 1:] & obs[1:, 1:, 1:]
        mask = np.zeros_like(obs)
        mask[:-1, :-1, :-1] = cube
        vol = self.tsdf.astype(np.float32)
        if not mask.any() or vol[mask].min() > 0 or vol[mask].max() < 0:
            return trimesh.Trimesh()
        try:
            verts, faces, _, _ = measure.marching_cubes(vol, level=0.0, mask=mask,
                                                        spacing=(self.voxel_size,) * 3)
        except (ValueError, RuntimeError):
            return trimesh.Trimesh()
        # Each vertex lies on a grid edge: both voxels of that edge must be confident.
        g = verts / self.voxel_size
        lo = np.clip(np.floor(g + 1e-6).astype(int), 0, self.dims - 1)
        hi = np.clip(np.ceil(g - 1e-6).astype(int), 0, self.dims - 1)
        good = obs[lo[:, 0], lo[:, 1], lo[:, 2]] & obs[hi[:, 0], hi[:, 1], hi[:, 2]]
        faces = faces[good[faces].all(axis=1)]
        mesh = trimesh.Trimesh(verts + self.origin, faces, process=False)
        mesh.remove_unreferenced_vertices()
        return mesh


def depth_image(volume: TsdfVolume, camera: CameraModel, X_WC: np.ndarray,
                chunk: int = 20000) -> np.ndarray:
    """The z-depth image (H, W) the coarse map predicts for a view (inf: no hit), by ray
    casting every pixel; the NeRF samples around it at query time."""
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    rays = camera.pixel_rays(u.ravel().astype(float), v.ravel().astype(float))
    out = np.empty(len(rays), np.float32)
    for a in range(0, len(rays), chunk):
        out[a:a + chunk] = volume.cast_rays(X_WC, rays[a:a + chunk]).depth
    return out.reshape(camera.height, camera.width)


def make_volume_factory(scene):
    """A function that returns a fresh, empty coarse TSDF for ``scene`` (a
    gainfield.scene.Scene): the flight volume and evaluation box, padded by a voxel, at
    ``planning.l_res``, with the scene's truncation, depth range and the camera's free
    radius (:func:`camera_free_radius`) and unobserved inflation
    (:func:`unobserved_inflation`)."""
    p = scene.config.planning
    lo, hi = scene.flight_bounds()
    elo, ehi = scene.evaluation_bounds()
    lo = np.minimum(lo, elo) - p.l_res
    hi = np.maximum(hi, ehi) + p.l_res
    free_radius = camera_free_radius(scene)
    unobserved = unobserved_inflation(scene)
    return lambda: TsdfVolume(lo, hi, p.l_res, p.truncation, p.d_n, p.d_f,
                              camera_free_radius=free_radius, unobserved_inflation=unobserved)


def unobserved_inflation(scene) -> float:
    """How far the vehicle's centre keeps from unobserved voxels: its body radius
    (``scene.collision_radius``) plus one coarse voxel, as a surface may lie anywhere in
    an unobserved voxel (up to half a diagonal from its centre) and the tracker strays a
    little from the path.  Inflating only occupied space let childroom seed 2 plan a goal
    one voxel from unobserved space above a bed: it collided there (clearance 0.122 m
    against a 0.125 m body).  Never more than the occupied inflation (see
    :meth:`TsdfVolume.inflated`)."""
    return scene.collision_radius + float(scene.config.planning.l_res)


def camera_free_radius(scene) -> float:
    """The ball around the camera that each frame marks observed free: the vehicle's own
    body, ``scene.collision_radius`` (the mission monitor ends a flight as a collision
    when a surface comes closer, so while it flies no surface lies there), and at least
    the half-diagonal of a coarse voxel, so the voxel the vehicle is in is free.

    Only what is known to be free: a ball as large as the inflation plus two lattice
    steps (0.8 m indoors, 7 m on alexander) marked unseen space free, e.g. the top of a
    bed 0.5 m under a vehicle whose camera looks ahead; the planner then set goals 5 cm
    above it and the childroom mission ended in a collision."""
    return max(scene.collision_radius, 0.5 * math.sqrt(3.0) * float(scene.config.planning.l_res))
