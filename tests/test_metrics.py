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


def test_the_fast_box_cut_is_the_surface_crop_mesh_cuts_and_samples_it_as_trimesh_does():
    from gainfield.metrics import _closed_box, mesh_area, sample_surface, surface_in_box
    from gainfield.scene import crop_mesh

    # A sphere and a plane crossing every face of the box, and triangles wholly outside it.
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    plane = _plane(size=3.0, z=0.2)
    far = _plane(size=0.5, z=5.0)
    mesh = trimesh.util.concatenate([sphere, plane, far])
    lo, hi = np.array([-0.7, -0.8, -0.6]), np.array([0.6, 0.9, 0.5])
    cut = surface_in_box(mesh.vertices, mesh.faces, lo, hi)
    # against trimesh's slicing of the box the cut closes (1e-9 wider): the same area to 1e-10
    # (the two round the vertices within that tolerance of a plane differently)
    reference = crop_mesh(mesh, *_closed_box(lo, hi))
    assert 0.0 < cut.area < mesh.area
    assert cut.area == pytest.approx(reference.area, rel=1e-10)
    assert mesh_area(mesh) == pytest.approx(mesh.area, rel=1e-12)
    # The same surface: each cut face's centroid lies on the reference's cut surface, and
    # the samples spread over the sphere and the plane as their areas inside the box.
    centroids = cut.vertices[cut.faces].mean(axis=1)
    _, dist, _ = trimesh.proximity.closest_point(reference, centroids)
    assert dist.max() < 2e-9   # a vertex may move by the closing tolerance (1e-9 here)
    pts = sample_surface(cut, 40_000, seed=3)
    assert np.all((pts >= lo - 1e-9) & (pts <= hi + 1e-9))
    on_plane = np.abs(pts[:, 2] - 0.2) < 1e-3
    plane_area = crop_mesh(plane, lo, hi).area
    assert on_plane.mean() == pytest.approx(plane_area / reference.area, abs=0.01)
    # Nothing in the box, or a box around everything.
    assert surface_in_box(far.vertices, far.faces, lo, hi).area == 0.0
    big = surface_in_box(mesh.vertices, mesh.faces, lo - 10, hi + 10)
    assert big.area == pytest.approx(mesh.area, rel=1e-12) and len(big.faces) == len(mesh.faces)


def test_a_room_whose_walls_lie_on_the_box_faces_is_inside_it():
    """The childroom's walls, floor and ceiling lie on its evaluation box: they are the scene,
    and the samples' inside test counts them in, so the box's area must too (trimesh's plane
    slicing drops faces lying in the plane: the old protocol read 39 of the room's 183 m^2)."""
    from gainfield.metrics import sample_surface_protocol, surface_in_box

    room = trimesh.creation.box(extents=(2.0, 2.0, 2.0))      # walls on x, y, z = +-1
    # A floor on z = -1 reaching past the walls: cut at them, kept where it lies in the box face.
    floor = trimesh.Trimesh([[-2, -2, -1], [2, -2, -1], [2, 2, -1], [-2, 2, -1]], [[0, 1, 2], [0, 2, 3]])
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    assert surface_in_box(room.vertices, room.faces, lo, hi).area == pytest.approx(24.0)
    assert surface_in_box(floor.vertices, floor.faces, lo, hi).area == pytest.approx(4.0)
    s = sample_surface_protocol(room, lo, hi, margin=0.5, count=10_000, seed=0)
    assert s.area_in_box == pytest.approx(24.0) and s.inside.all()
    assert abs(len(s.points) - 10_000) <= 1
    # A wall a rounding error outside its box face (a room moved or turned) is still inside.
    nudged = room.copy()
    nudged.vertices[nudged.vertices[:, 0] > 0, 0] += 1e-12
    assert surface_in_box(nudged.vertices, nudged.faces, lo, hi).area == pytest.approx(24.0)
    s = sample_surface_protocol(nudged, lo, hi, margin=0.5, count=10_000, seed=0)
    assert s.area_in_box == pytest.approx(24.0) and s.inside.all()
