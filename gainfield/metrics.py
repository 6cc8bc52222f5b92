"""Evaluation metrics of the paper: image quality and surface quality.

Images (uint8 RGB, or float in [0, 1] with ``data_range=1``):

- ``psnr``: over the full image, 10 log10(data_range^2 / MSE).  Identical images give
  ``inf`` (documented, not an error).
- ``ssim``: scikit-image's structural similarity over the colour image.
- ``depth_l1``: mean |predicted - true| depth over pixels with a valid true depth (finite,
  > 0); a predicted depth that is invalid there counts as 0 (its error is the true depth).

Surfaces, with the iMAP / NICE-SLAM definitions on seeded uniform point samples (nearest
neighbours by SciPy's k-d tree), under this crop rule: *crop what is scored, never what it
is scored against*.  With B the scene's evaluation box and B+ the box grown by a margin
(10% of its diagonal):

- Accuracy: mean distance from each reconstructed point **in B** to the **whole**
  ground-truth surface (sampled in B+; a point farther than the margin from every sample
  in B+ is measured to the exact ground-truth mesh);
- Completion: mean distance from each **observable** ground-truth point **in B** to the
  **whole** reconstruction (sampled in B+);
- Completion ratio: share of observable ground-truth points in B closer than the threshold
  to the reconstruction.

*Observable* (:func:`observable_mask`): some position the vehicle can reach (free space of
the flight volume, connected to the start) sees the point within the sensor's range.  A
mesh's faces can lie where no camera can ever look: the top of a plinth under the walls
that stand on it, a roof's underside inside the building, the floor under a cupboard.  No
method can complete them, so they would only lower every method's Completion by the same
unreachable amount (a quarter of the cabin's surface in its box, more than a third of
alexander's).  The figures over the whole surface in B are reported beside them
(``whole_surface``), as is the observable share.

Both surfaces are sampled at the same density: ``count`` points over the ground truth's
area in B, and as many points per square metre on everything else (capped at 4 x count
for a reconstruction of huge area).  So a reconstructed floor that continues past the
box's lower face is measured to the real floor beside it, not to the nearest wall.  The
ceiling of these figures (the ground truth scored against a second sample of itself) is
what sampling alone costs: :func:`surface_ceiling`.

An empty reconstruction (nothing inside the box) is not an error: it gets the documented
worst case, Accuracy = Completion = inf and Completion ratio = 0, with ``empty=True``.
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
from scipy.spatial import cKDTree


class MetricsError(ValueError):
    """Inputs a metric cannot be computed on (shapes, empty ground truth)."""


def _check_pair(a: np.ndarray, b: np.ndarray, what: str):
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        raise MetricsError(f"{what}: shapes differ, {a.shape} vs {b.shape}")
    if a.size == 0:
        raise MetricsError(f"{what}: empty images")
    return a, b


def psnr(pred: np.ndarray, true: np.ndarray, data_range: float = 255.0) -> float:
    pred, true = _check_pair(pred, true, "psnr")
    mse = float(np.mean((pred.astype(np.float64) - true.astype(np.float64)) ** 2))
    if mse == 0.0:
        return math.inf
    return 10.0 * math.log10(data_range**2 / mse)


def ssim(pred: np.ndarray, true: np.ndarray, data_range: float = 255.0) -> float:
    from skimage.metrics import structural_similarity

    pred, true = _check_pair(pred, true, "ssim")
    channel_axis = -1 if pred.ndim == 3 else None
    return float(structural_similarity(pred.astype(np.float64), true.astype(np.float64),
                                       data_range=data_range, channel_axis=channel_axis))


def depth_l1(pred: np.ndarray, true: np.ndarray) -> float:
    pred, true = _check_pair(pred, true, "depth_l1")
    valid = np.isfinite(true) & (true > 0)
    if not valid.any():
        raise MetricsError("depth_l1: the true depth image has no valid pixel")
    p = np.where(np.isfinite(pred) & (pred > 0), pred, 0.0)
    return float(np.mean(np.abs(p[valid] - true[valid])))


@dataclasses.dataclass
class SurfaceMetrics:
    accuracy: float          # metres
    completion: float        # metres
    completion_ratio: float  # in [0, 1]
    threshold: float         # metres
    num_reconstructed: int
    num_ground_truth: int
    empty: bool = False
    # Over the whole ground truth in the box, the faces no camera position can see included
    # (the figures above are over its observable part; see SurfaceEvaluator).
    completion_whole: float = math.nan
    completion_ratio_whole: float = math.nan
    observable_fraction: float = 1.0

    def as_dict(self) -> dict:
        """Values in cm (and the ratio), as the paper reports them."""
        return {"accuracy_cm": 100.0 * self.accuracy, "completion_cm": 100.0 * self.completion,
                "completion_ratio": self.completion_ratio, "threshold_cm": 100.0 * self.threshold,
                "num_reconstructed_points": self.num_reconstructed,
                "num_ground_truth_points": self.num_ground_truth, "empty": self.empty,
                "observable_fraction": self.observable_fraction,
                "whole_surface": {"completion_cm": 100.0 * self.completion_whole,
                                  "completion_ratio": self.completion_ratio_whole}}


def surface_metrics(reconstructed: np.ndarray, ground_truth: np.ndarray,
                    threshold: float) -> SurfaceMetrics:
    """Accuracy, Completion and Completion ratio between two point sets (N, 3), metres."""
    gt = np.asarray(ground_truth, float).reshape(-1, 3)
    rec = np.asarray(reconstructed, float).reshape(-1, 3)
    if len(gt) == 0:
        raise MetricsError("surface_metrics: the ground-truth point set is empty "
                           "(is the evaluation box around the scene?)")
    if threshold <= 0:
        raise MetricsError(f"surface_metrics: threshold must be positive, got {threshold}")
    if len(rec) == 0:
        return SurfaceMetrics(math.inf, math.inf, 0.0, threshold, 0, len(gt), empty=True)
    d_rec_to_gt, _ = cKDTree(gt).query(rec, workers=-1)
    d_gt_to_rec, _ = cKDTree(rec).query(gt, workers=-1)
    return SurfaceMetrics(float(d_rec_to_gt.mean()), float(d_gt_to_rec.mean()),
                          float((d_gt_to_rec < threshold).mean()), threshold, len(rec), len(gt))


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _classify_faces(vertices, faces, lo, hi):
    """Per face of (vertices, faces): 0 wholly beyond one face of the box [lo, hi], 1 wholly
    inside it, 2 crossing a face; and its area."""
    n = len(faces)
    code = np.empty(n, np.int8)
    area = np.empty(n, np.float64)
    for f in numba.prange(n):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        beyond = False
        inside = True
        for k in range(3):
            va, vb, vc = vertices[a, k], vertices[b, k], vertices[c, k]
            if (va < lo[k] and vb < lo[k] and vc < lo[k]) or (va > hi[k] and vb > hi[k] and vc > hi[k]):
                beyond = True
            if va < lo[k] or vb < lo[k] or vc < lo[k] or va > hi[k] or vb > hi[k] or vc > hi[k]:
                inside = False
        code[f] = 0 if beyond else (1 if inside else 2)
        ux, uy, uz = vertices[b, 0] - vertices[a, 0], vertices[b, 1] - vertices[a, 1], vertices[b, 2] - vertices[a, 2]
        wx, wy, wz = vertices[c, 0] - vertices[a, 0], vertices[c, 1] - vertices[a, 1], vertices[c, 2] - vertices[a, 2]
        cx, cy, cz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
        area[f] = 0.5 * math.sqrt(cx * cx + cy * cy + cz * cz)
    return code, area


@numba.njit(cache=True, error_model="numpy")
def _clip_faces(vertices, faces, lo, hi):
    """The triangles (M, 3, 3) of faces clipped to the closed box [lo, hi] (Sutherland-Hodgman
    against its six half-spaces, each polygon fanned from its first vertex): a face lying in
    a box face is kept whole, as the inside test of the samples counts it in."""
    # A triangle clipped by six planes has at most 9 vertices (7 triangles); rounding can add
    # one at a plane a face grazes, so the buffers hold 16 and a polygon never grows past them.
    cap = 16
    out = np.empty(((cap - 2) * len(faces), 3, 3))
    m = 0
    poly = np.empty((cap, 3))
    nxt = np.empty((cap, 3))
    for f in range(len(faces)):
        for j in range(3):
            poly[j] = vertices[faces[f, j]]
        n = 3
        for k in range(3):
            for side in range(2):
                bound = lo[k] if side == 0 else hi[k]
                sign = 1.0 if side == 0 else -1.0
                c = 0
                for e in range(n):
                    if c > cap - 2:
                        break
                    p, q = poly[e], poly[(e + 1) % n]
                    dp, dq = sign * (p[k] - bound), sign * (q[k] - bound)
                    if dp >= 0.0 and dq >= 0.0:
                        nxt[c] = q
                        c += 1
                    elif dp >= 0.0:
                        nxt[c] = p + (dp / (dp - dq)) * (q - p)
                        nxt[c, k] = bound
                        c += 1
                    elif dq >= 0.0:
                        nxt[c] = p + (dp / (dp - dq)) * (q - p)
                        nxt[c, k] = bound
                        nxt[c + 1] = q
                        c += 2
                n = c
                poly[:n] = nxt[:n]
                if n < 3:
                    break
            if n < 3:
                break
        for t in range(1, n - 1):
            out[m, 0], out[m, 1], out[m, 2] = poly[0], poly[t], poly[t + 1]
            m += 1
    return out[:m]


def _closed_box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """The box [lo, hi] grown by a rounding tolerance (1e-9 of its size): a face meant to
    lie in a box face (a room's wall, moved or turned by a transform) stays inside."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    tol = 1e-9 * max(1.0, float(np.abs(hi - lo).max()), float(np.abs(lo).max()), float(np.abs(hi).max()))
    return lo - tol, hi + tol


@dataclasses.dataclass
class BoxedSurface:
    """The part of a mesh inside a box: vertices (V, 3), faces (F, 3) and their areas (F,)."""

    vertices: np.ndarray
    faces: np.ndarray
    areas: np.ndarray

    @property
    def area(self) -> float:
        return float(self.areas.sum())


def surface_in_box(vertices, faces, lo, hi) -> BoxedSurface:
    """The part of the mesh (vertices, faces) inside the closed box [lo, hi]: faces wholly
    inside kept as they are, faces wholly beyond one box face dropped, and only the faces
    crossing one clipped (:func:`_clip_faces`), in one compiled pass over the faces.  Faces
    lying in a box face (a room's walls on its evaluation box) are inside, as the samples'
    inside test counts them; otherwise it is the surface ``crop_mesh`` cuts (the tests
    compare them), which drops such faces."""
    vertices = np.ascontiguousarray(vertices, np.float64)
    faces = np.ascontiguousarray(faces, np.int64)
    lo, hi = _closed_box(lo, hi)
    if len(faces) == 0:
        return BoxedSurface(vertices[:0], faces[:0], np.zeros(0))
    code, area = _classify_faces(vertices, faces, lo, hi)
    inside = code == 1
    crossing = code == 2
    kept_faces, kept_areas = faces[inside], area[inside]
    if not crossing.any():
        return BoxedSurface(vertices, kept_faces, kept_areas)
    pieces = _clip_faces(vertices, faces[crossing], lo, hi)
    k = len(pieces)
    piece_faces = np.arange(3 * k, dtype=np.int64).reshape(-1, 3)
    piece_vertices = pieces.reshape(-1, 3)
    _, piece_areas = _classify_faces(piece_vertices, piece_faces, lo, hi)
    return BoxedSurface(np.concatenate([vertices, piece_vertices]),
                        np.concatenate([kept_faces, piece_faces + len(vertices)]),
                        np.concatenate([kept_areas, piece_areas]))


def mesh_area(mesh) -> float:
    """The total area of a mesh (m^2), as ``mesh.area`` but in one compiled pass."""
    if not _has_faces(mesh):
        return 0.0
    inf = np.full(3, np.inf)   # the classifying pass over an unbounded box: its areas only
    return float(_classify_faces(np.ascontiguousarray(mesh.vertices, np.float64),
                                 np.ascontiguousarray(mesh.faces, np.int64), -inf, inf)[1].sum())


def sample_surface(surface: BoxedSurface, count: int, seed: int = 0) -> np.ndarray:
    """``count`` seeded points (count, 3) uniform over a surface: a face drawn with probability
    proportional to its area, a point uniform in it (trimesh's ``sample_surface`` rule)."""
    total = surface.area
    if count <= 0 or total <= 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    face = np.searchsorted(np.cumsum(surface.areas), rng.random(count) * total, side="right")
    # a draw at the very end (the sum and the cumulative sum round apart) is the last face
    # with an area, never a zero-area piece after it
    face = np.minimum(face, int(np.flatnonzero(surface.areas > 0)[-1]))
    r = rng.random((count, 2))
    flip = r.sum(axis=1) > 1.0
    r[flip] = 1.0 - r[flip]
    tri = surface.vertices[surface.faces[face]]
    a = tri[:, 0]
    return a + r[:, :1] * (tri[:, 1] - a) + r[:, 1:] * (tri[:, 2] - a)


def _has_faces(mesh) -> bool:
    return mesh is not None and len(getattr(mesh, "faces", [])) > 0


def sample_mesh_in_box(mesh, lo, hi, count: int = 300_000, seed: int = 0) -> np.ndarray:
    """Seeded uniform surface samples of ``mesh`` cropped to the box [lo, hi]."""
    if not _has_faces(mesh):
        return np.zeros((0, 3))
    return sample_surface(surface_in_box(mesh.vertices, mesh.faces, lo, hi), count, seed=seed)


def _inside(points: np.ndarray, lo, hi) -> np.ndarray:
    lo, hi = _closed_box(lo, hi)
    return np.all((points >= lo) & (points <= hi), axis=1)


@dataclasses.dataclass
class SurfaceSample:
    """Points on a surface inside the grown box, and which of them lie in the box."""

    points: np.ndarray   # (N, 3)
    inside: np.ndarray   # (N,) bool
    area_in_box: float   # m^2 of the surface inside the box


def sample_surface_protocol(mesh, lo, hi, margin: float, density: float | None = None,
                            count: int = 300_000, seed: int = 0,
                            max_count: int | None = None) -> SurfaceSample:
    """Samples ``mesh`` in the box grown by ``margin`` at ``density`` points per m^2 (or,
    with ``density=None``, ``count`` points over its area inside [lo, hi])."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    empty = SurfaceSample(np.zeros((0, 3)), np.zeros(0, bool), 0.0)
    if not _has_faces(mesh):
        return empty
    grown = surface_in_box(mesh.vertices, mesh.faces, lo - margin, hi + margin)
    if len(grown.faces) == 0 or grown.area <= 0:
        return empty
    area_in = surface_in_box(grown.vertices, grown.faces, lo, hi).area
    if density is None:
        if area_in <= 0:
            return empty
        density = count / area_in
    n = int(round(density * grown.area))
    if max_count is not None:
        n = min(n, max_count)
    if n <= 0:
        return empty
    pts = sample_surface(grown, n, seed=seed)
    return SurfaceSample(pts, _inside(pts, lo, hi), area_in)


def evaluation_margin(lo, hi) -> float:
    """How far past the evaluation box the surfaces are sampled: 10% of its diagonal."""
    return 0.1 * float(np.linalg.norm(np.asarray(hi, float) - np.asarray(lo, float)))


def protocol_metrics(rec: SurfaceSample, gt: SurfaceSample, threshold: float,
                     exact_distance=None, margin: float = math.inf,
                     observable: np.ndarray | None = None) -> SurfaceMetrics:
    """Accuracy over ``rec``'s points in the box against all of ``gt``'s, completion over
    ``gt``'s points in the box against all of ``rec``'s (see the module docstring).
    ``exact_distance`` (points -> distances to the true surface) replaces the sampled
    distance of reconstructed points farther than ``margin`` from every sample.
    ``observable`` (over ``gt``'s points in the box): Completion and its ratio average
    over these only; the figures over all of them are kept as ``*_whole``."""
    if threshold <= 0:
        raise MetricsError(f"surface metrics: threshold must be positive, got {threshold}")
    gt_in = gt.points[gt.inside]
    if len(gt_in) == 0:
        raise MetricsError("surface metrics: the ground truth has no point in the evaluation box "
                           "(is the evaluation box around the scene?)")
    keep = np.ones(len(gt_in), bool) if observable is None else np.asarray(observable, bool)
    if keep.shape != (len(gt_in),):
        raise MetricsError(f"surface metrics: the observable mask has shape {keep.shape}, "
                           f"expected ({len(gt_in)},): one flag per ground-truth point in the box")
    if not keep.any():
        raise MetricsError("surface metrics: no ground-truth point in the evaluation box is "
                           "observable from the flight volume")
    share = float(keep.mean())
    rec_in = rec.points[rec.inside]
    if len(rec_in) == 0:
        return SurfaceMetrics(math.inf, math.inf, 0.0, threshold, 0, int(keep.sum()), empty=True,
                              completion_whole=math.inf, completion_ratio_whole=0.0,
                              observable_fraction=share)
    d_acc, _ = cKDTree(gt.points).query(rec_in, workers=-1)
    if exact_distance is not None:
        far = d_acc > margin
        if far.any():
            d_acc[far] = np.minimum(d_acc[far], exact_distance(rec_in[far]))
    d_comp, _ = cKDTree(rec.points).query(gt_in, workers=-1)
    return SurfaceMetrics(float(d_acc.mean()), float(d_comp[keep].mean()),
                          float((d_comp[keep] < threshold).mean()), threshold, len(rec_in),
                          int(keep.sum()), completion_whole=float(d_comp.mean()),
                          completion_ratio_whole=float((d_comp < threshold).mean()),
                          observable_fraction=share)


OBSERVABLE_RAYS = 256   # directions tried from each ground-truth point (see observable_mask)
_OBSERVABLE_VERSION = 1  # bump when the rule changes: the disk cache keys on it


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _reaches(origins, directions, t_min, t_max, lo, voxel, reachable, step):
    """Per ray: does the segment o + t d, t in [t_min, t_max[i]), pass through a voxel of
    the boolean grid ``reachable`` (voxel ``voxel``, corner ``lo``)?  Sampled every
    ``step`` along the ray; stops at the first such sample."""
    n = origins.shape[0]
    out = np.zeros(n, np.bool_)
    nx, ny, nz = reachable.shape
    for i in numba.prange(n):
        t = t_min
        while t < t_max[i]:
            ix = int(math.floor((origins[i, 0] + t * directions[i, 0] - lo[0]) / voxel))
            iy = int(math.floor((origins[i, 1] + t * directions[i, 1] - lo[1]) / voxel))
            iz = int(math.floor((origins[i, 2] + t * directions[i, 2] - lo[2]) / voxel))
            if 0 <= ix < nx and 0 <= iy < ny and 0 <= iz < nz and reachable[ix, iy, iz]:
                out[i] = True
                break
            t += step
    return out


def reachable_space(scene) -> tuple[np.ndarray, np.ndarray, float]:
    """Where the vehicle's camera can be: (grid (nx, ny, nz) bool, its corner lo, voxel).

    The voxels (the coarse TSDF's ``planning.l_res``) of the flight volume whose centre
    keeps the vehicle clearance from the ground truth, face-connected to the start's voxel
    (or to the free voxel nearest the start): space sealed off by surfaces (the inside of
    a closed building) is not reachable however large it is."""
    from scipy import ndimage

    lo, hi = scene.flight_bounds()
    voxel = float(scene.config.planning.l_res)
    shape = np.maximum(np.ceil((hi - lo) / voxel).astype(int), 1)
    axes = [lo[k] + voxel * (np.arange(shape[k]) + 0.5) for k in range(3)]
    free = np.zeros(tuple(shape), bool)
    gy, gz = np.meshgrid(axes[1], axes[2], indexing="ij")
    for i, x in enumerate(axes[0]):   # a slab at a time: the centres of a large grid stay small
        slab = np.stack([np.full(gy.size, x), gy.ravel(), gz.ravel()], axis=1)
        free[i] = (scene.clearance(slab) >= float(scene.config.vehicle_clearance)).reshape(gy.shape)
    if not free.any():
        raise MetricsError(f"scene '{scene.name}': no voxel of the flight volume {lo.tolist()} - "
                           f"{hi.tolist()} keeps the vehicle clearance of "
                           f"{scene.config.vehicle_clearance} m from the surfaces")
    labels, _ = ndimage.label(free)
    start, _ = scene.start_pose()
    idx = np.argwhere(free)
    nearest = idx[np.argmin(np.linalg.norm(lo + voxel * (idx + 0.5) - start, axis=1))]
    return labels == labels[tuple(nearest)], lo, voxel


def _observable_key(scene, points, rays, seed) -> str:
    import hashlib

    mesh = scene.ground_truth_mesh()
    c = scene.config
    h = hashlib.sha256()
    for a in (np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64),
              np.asarray(points, np.float64), *scene.flight_bounds(), scene.start_pose()[0]):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr((_OBSERVABLE_VERSION, float(c.vehicle_clearance), float(c.planning.l_res),
                   float(c.camera.depth_min), float(c.camera.depth_max), int(rays), int(seed))).encode())
    return h.hexdigest()[:24]


def observable_mask(scene, points: np.ndarray, rays: int = OBSERVABLE_RAYS, seed: int = 0,
                    cache: bool = True) -> np.ndarray:
    """Which ground-truth points (N, 3) some camera position could see: True where one of
    ``rays`` seeded random directions (drawn anew for each point) leaves the point and,
    before it meets a surface and within the sensor's range [depth_min, depth_max], passes
    through reachable space (:func:`reachable_space`).  The faces no position can see (a
    plinth's top under the walls that stand on it, a roof's underside inside the building,
    the floor under a cupboard) are False.

    A point visible only through a cone narrower than ~4 pi / ``rays`` sr can be missed
    (counted unobservable): the observable share reads 0.731 / 0.737 / 0.743 / 0.746 / 0.749
    with 32 / 64 / 128 / 256 / 512 rays on the cabin, 0.618 / 0.619 / 0.619 / 0.619 / 0.620
    on alexander, 0.861 / 0.869 / 0.873 / 0.875 / 0.877 on the childroom.  The result is
    cached on disk (``$GAINFIELD_CACHE`` or ``~/.cache/gainfield``), keyed by the mesh, the
    points and every input above."""
    import open3d as o3d

    from gainfield.scene import _cache_dir

    pts = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3))
    if len(pts) == 0:
        return np.zeros(0, bool)
    path = _cache_dir() / "observable" / f"{scene.name}-{_observable_key(scene, pts, rays, seed)}.npy"
    if cache and path.is_file():
        mask = np.load(path)
        if mask.shape == (len(pts),):
            return mask
    reachable, lo, voxel = reachable_space(scene)
    cam = scene.config.camera
    raycaster = scene._raycasting_scene()
    rng = np.random.default_rng(seed)
    eps = 1e-3 * voxel   # off the point's own face before the ray cast
    # past the sensor's range, or past where the ray has left the (convex) flight volume
    f_lo, f_hi = scene.flight_bounds()
    reach = np.minimum(float(cam.depth_max), np.linalg.norm(pts - 0.5 * (f_lo + f_hi), axis=1)
                       + float(np.linalg.norm(f_hi - f_lo)))
    seen = np.zeros(len(pts), bool)
    for _ in range(int(rays)):
        todo = np.flatnonzero(~seen)
        if len(todo) == 0:
            break
        d = rng.normal(size=(len(todo), 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = pts[todo] + eps * d
        hit = raycaster.cast_rays(o3d.core.Tensor(np.hstack([o, d]).astype(np.float32)))["t_hit"].numpy()
        t_max = np.minimum(np.where(np.isfinite(hit), hit.astype(np.float64), np.inf), reach[todo])
        seen[todo[_reaches(o, d, float(cam.depth_min), t_max, lo, voxel, reachable, 0.5 * voxel)]] = True
    if cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npy")
            np.save(tmp, seen)
            tmp.replace(path)
        except OSError:
            pass  # a read-only cache only costs the recomputation
    return seen


MIN_AREA_FRACTION = 0.05  # below this share of the ground truth's area a mesh is "near-empty"


class SurfaceEvaluator:
    """The ground-truth side of the surface protocol for one scene, sampled once (seeded,
    independent of any mission): scores reconstructed meshes and states the ceiling.
    ``observable=False`` averages Completion over every ground-truth point in the box (the
    ``whole_surface`` figures become the headline ones)."""

    def __init__(self, scene, count: int = 300_000, seed: int = 0, threshold: float | None = None,
                 observable: bool = True):
        self.scene = scene
        self.lo, self.hi = scene.evaluation_bounds()
        self.margin = evaluation_margin(self.lo, self.hi)
        self.count = int(count)
        self.seed = int(seed)
        self.threshold = float(threshold if threshold is not None else scene.config.completion_threshold)
        self.gt = sample_surface_protocol(scene.ground_truth_mesh(), self.lo, self.hi, self.margin,
                                          count=self.count, seed=self.seed)
        if not self.gt.inside.any():
            raise MetricsError(f"scene '{scene.name}': no ground-truth surface inside the "
                               f"evaluation box {self.lo.tolist()} - {self.hi.tolist()}")
        self.density = self.count / self.gt.area_in_box
        self.observable = (observable_mask(scene, self.gt.points[self.gt.inside])
                           if observable else np.ones(int(self.gt.inside.sum()), bool))

    @property
    def ground_truth_points(self) -> np.ndarray:
        """The observable ground-truth samples inside the box (what completion is averaged
        over)."""
        return self.gt.points[self.gt.inside][self.observable]

    def sample(self, mesh, seed: int = 1) -> SurfaceSample:
        return sample_surface_protocol(mesh, self.lo, self.hi, self.margin, density=self.density,
                                       seed=seed, max_count=4 * self.count)

    def score(self, mesh, seed: int = 1) -> SurfaceMetrics:
        """Acc / Comp / C.R. of a reconstructed mesh (sampled with ``seed``)."""
        return self.score_sample(self.sample(mesh, seed))

    def score_sample(self, sample: SurfaceSample) -> SurfaceMetrics:
        return protocol_metrics(sample, self.gt, self.threshold,
                                exact_distance=self.scene.distance_to_surface, margin=self.margin,
                                observable=self.observable)

    def coverage_error(self, sample: SurfaceSample) -> str | None:
        """Why a reconstruction's surface figures would mean nothing, or None: a mesh whose
        area inside the box is under ``MIN_AREA_FRACTION`` of the ground truth's is empty or
        near-empty (a failed extraction), and its Accuracy over a few triangles says
        nothing of the reconstruction."""
        ratio = sample.area_in_box / self.gt.area_in_box
        if ratio >= MIN_AREA_FRACTION:
            return None
        return (f"empty or near-empty mesh: {sample.area_in_box:.3g} m^2 of surface inside the "
                f"evaluation box, {100 * ratio:.1f}% of the ground truth's {self.gt.area_in_box:.3g} m^2 "
                f"(at least {100 * MIN_AREA_FRACTION:.0f}% expected); no surface figures")

    def ceiling(self) -> SurfaceMetrics:
        """The ground truth scored as a reconstruction (a second, independent sample):
        the best any method can read under this protocol."""
        return self.score(self.scene.ground_truth_mesh(), seed=self.seed + 1)


def mesh_metrics(reconstructed_mesh, scene, count: int = 300_000, seed: int = 0,
                 threshold: float | None = None) -> SurfaceMetrics:
    """Surface metrics of a reconstructed mesh against a scene's ground truth under the
    crop rule above (ground truth sampled with ``seed``, the reconstruction with
    ``seed + 1``)."""
    return SurfaceEvaluator(scene, count, seed, threshold).score(reconstructed_mesh, seed=seed + 1)
