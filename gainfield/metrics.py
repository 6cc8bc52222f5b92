"""Evaluation metrics of the paper: image quality and surface quality.

Images (uint8 RGB, or float in [0, 1] with ``data_range=1``):

- ``psnr``: over the full image, 10 log10(data_range^2 / MSE).  Identical images give
  ``inf`` (documented, not an error).
- ``ssim``: scikit-image's structural similarity over the colour image.
- ``depth_l1``: mean |predicted - true| depth over pixels with a valid true depth (finite,
  > 0); a predicted depth that is invalid there counts as 0 (its error is the true depth).

Surfaces, with the iMAP / NICE-SLAM definitions on point samples (both surfaces cropped
to the scene's evaluation box, ~300k seeded points each, nearest neighbours by SciPy's
k-d tree):

- Accuracy: mean distance from reconstructed points to the nearest ground-truth point;
- Completion: mean distance from ground-truth points to the nearest reconstructed point;
- Completion ratio: share of ground-truth points closer than the threshold to the
  reconstruction.

An empty reconstruction (nothing inside the box) is not an error: it gets the documented
worst case, Accuracy = Completion = inf and Completion ratio = 0, with ``empty=True``.
"""

from __future__ import annotations

import dataclasses
import math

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

    def as_dict(self) -> dict:
        """Values in cm (and the ratio), as the paper reports them."""
        return {"accuracy_cm": 100.0 * self.accuracy, "completion_cm": 100.0 * self.completion,
                "completion_ratio": self.completion_ratio, "threshold_cm": 100.0 * self.threshold,
                "num_reconstructed_points": self.num_reconstructed,
                "num_ground_truth_points": self.num_ground_truth, "empty": self.empty}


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


def sample_mesh_in_box(mesh, lo, hi, count: int = 300_000, seed: int = 0) -> np.ndarray:
    """Seeded uniform surface samples of ``mesh`` cropped to the box [lo, hi]."""
    import trimesh

    from gainfield.scene import crop_mesh

    if mesh is None or len(getattr(mesh, "faces", [])) == 0:
        return np.zeros((0, 3))
    cropped = crop_mesh(mesh, np.asarray(lo, float), np.asarray(hi, float))
    if len(cropped.faces) == 0 or cropped.area <= 0:
        return np.zeros((0, 3))
    pts, _ = trimesh.sample.sample_surface(cropped, count, seed=seed)
    return np.asarray(pts)


def mesh_metrics(reconstructed_mesh, scene, count: int = 300_000, seed: int = 0,
                 threshold: float | None = None) -> SurfaceMetrics:
    """Surface metrics of a reconstructed mesh against a scene's ground truth, both
    sampled with ``count`` seeded points inside the scene's evaluation box."""
    lo, hi = scene.evaluation_bounds()
    rec = sample_mesh_in_box(reconstructed_mesh, lo, hi, count, seed)
    gt = scene.sample_surface(count, seed=seed, crop=True)
    return surface_metrics(rec, gt, threshold if threshold is not None
                           else scene.config.completion_threshold)
