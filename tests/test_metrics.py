"""Evaluation metrics: images and surfaces."""

import math

import numpy as np
import pytest
import trimesh

from gainfield.metrics import (MetricsError, depth_l1, mesh_metrics, psnr, sample_mesh_in_box, ssim,
                               surface_metrics)


def test_psnr_identical_is_infinite_and_known_noise_matches_formula():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (64, 64, 3)).astype(np.uint8)
    assert psnr(img, img) == math.inf
    noisy = np.clip(img.astype(float) + rng.normal(0, 5, img.shape), 0, 255)
    mse = np.mean((noisy - img) ** 2)
    assert psnr(noisy, img) == pytest.approx(10 * math.log10(255**2 / mse))
    assert psnr(noisy, img) == pytest.approx(20 * math.log10(255 / 5), abs=0.3)
    assert psnr(noisy / 255, img / 255, data_range=1.0) == pytest.approx(psnr(noisy, img))
    with pytest.raises(MetricsError, match="shapes differ"):
        psnr(img, img[:10])


def test_ssim_and_depth_l1():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (64, 64, 3)).astype(np.uint8)
    assert ssim(img, img) == pytest.approx(1.0)
    assert ssim(255 - img, img) < 0.5
    true = np.full((4, 4), 2.0)
    true[0, 0] = np.inf
    pred = true + 0.1
    pred[1, 1] = 0.0  # invalid prediction: its error is the true depth
    assert depth_l1(pred, true) == pytest.approx((14 * 0.1 + 2.0) / 15)
    with pytest.raises(MetricsError, match="no valid pixel"):
        depth_l1(true, np.zeros((4, 4)))


def _plane(size=2.0, z=0.0):
    m = trimesh.creation.box(extents=(size, size, 1e-4))
    m.apply_translation((0, 0, z))
    return m


def test_surface_compared_with_itself_and_shifted():
    m = _plane()
    lo, hi = np.array([-1.2, -1.2, -0.5]), np.array([1.2, 1.2, 0.5])
    gt = sample_mesh_in_box(m, lo, hi, 100_000, seed=0)
    same = surface_metrics(gt, gt, threshold=0.01)
    assert same.accuracy == 0.0 and same.completion == 0.0 and same.completion_ratio == 1.0
    d = 0.03
    shifted = sample_mesh_in_box(_plane(z=d), lo, hi, 100_000, seed=1)
    s = surface_metrics(shifted, gt, threshold=0.01)
    assert s.accuracy == pytest.approx(d, abs=0.004)
    assert s.completion == pytest.approx(d, abs=0.004)
    assert s.completion_ratio == 0.0
    assert surface_metrics(shifted, gt, threshold=0.05).completion_ratio > 0.99
    # The shift is symmetric; half of it is not: the x < 0 half of the shifted plane is
    # d from the truth (accuracy d), the truth's x > 0 half is on average ~0.6 m from it
    # (completion), and only the truth's covered half is within 5 cm (C.R. ~0.5, where a
    # ratio over the reconstructed points would read 1).
    half = shifted[shifted[:, 0] < 0]
    h = surface_metrics(half, gt, threshold=0.05)
    assert h.accuracy == pytest.approx(d, abs=0.004)
    assert h.completion > 0.25 and h.completion_ratio == pytest.approx(0.5 + 0.05 / 2.4, abs=0.02)


def test_empty_reconstruction_gets_documented_worst_case(cabin):
    r = mesh_metrics(trimesh.Trimesh(), cabin, count=1000)
    assert r.empty and r.accuracy == math.inf and r.completion == math.inf
    assert r.completion_ratio == 0.0
    far_away = _plane(z=100.0)
    r = mesh_metrics(far_away, cabin, count=1000)
    assert r.empty
    with pytest.raises(MetricsError, match="ground-truth point set is empty"):
        surface_metrics(np.zeros((3, 3)), np.zeros((0, 3)), 0.01)


def test_ground_truth_against_a_second_sample_reads_the_sampling_floor(cabin):
    """Two independent uniform samples of one surface at density rho (points per m^2) are
    apart by the mean nearest-neighbour distance of a planar Poisson process, 0.5 /
    sqrt(rho): the ceiling of the protocol.  (Scoring a sample against itself, as this
    test once did, reads 0 and cannot fail.)"""
    from gainfield.metrics import SurfaceEvaluator

    ev = SurfaceEvaluator(cabin, count=50_000, seed=0)
    r = ev.ceiling()
    expected = 0.5 / math.sqrt(ev.density)
    assert r.accuracy == pytest.approx(expected, rel=0.15)
    assert r.completion == pytest.approx(expected, rel=0.15)
    assert 0.0 < r.completion_ratio < 0.6  # a 1 cm threshold at ~1.6 cm mean spacing
    assert r.as_dict()["accuracy_cm"] == pytest.approx(100 * r.accuracy)
