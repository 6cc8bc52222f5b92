"""The uncertainty NeRF on a tiny textured box rendered by the project's camera."""

import math

import numpy as np
import pytest
import torch
import trimesh

from gainfield.camera import CameraModel, look_at, view_pose
from gainfield.keyframe import Keyframe
from gainfield.metrics import psnr
from gainfield.nerf import (Nerf, NerfConfig, TriPlaneField, add_tv_gradient, config_overrides, render_rays,
                            render_variance, sample_depths)
from gainfield.plan import Handle, KeyframeLog
from gainfield.rendering import GroundTruthRenderer
from gainfield.scene import load_scene
from gainfield.models import procedural as P
from gainfield.systems.nerf_trainer import NerfTrainer

CAM = CameraModel(40, 40, math.radians(60))
BOX_LO, BOX_HI = np.array([-1.5, -1.5, -1.5]), np.array([1.5, 1.5, 1.5])


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory):
    """A 1 m cube with a bold checker texture, floating in front of a yellow background
    (not the grey of an untrained field)."""
    root = tmp_path_factory.mktemp("nerfbox")
    b = P.MeshBuilder()
    rng = np.random.default_rng(0)
    m = b.add_material(P.Material("check", P.texture_tiles(rng, colors=((0.9, 0.2, 0.1), (0.1, 0.3, 0.9)),
                                                           n=4, grout=0.0, size=64), tile=1.0))
    b.add_box(m, [-0.5, -0.5, -0.5], [0.5, 0.5, 0.5])
    b.write_obj(root / "box.obj")
    (root / "box.yaml").write_text(
        "start: {position: [2.5, 0.0, 0.0], yaw_deg: 180.0}\nvehicle_clearance: 0.1\n"
        "flight_volume: {min: [-3, -3, -3], max: [3, 3, 3]}\nbackground_rgb: [0.95, 0.9, 0.3]\n"
        "camera: {depth_max: 8.0}\n")
    return load_scene(root / "box.obj", overrides=root / "box.yaml")


def _views(center_azimuth, spread, n, radius=2.5):
    out = []
    for k in range(n):
        a = center_azimuth + spread * (k / max(1, n - 1) - 0.5)
        elev = 0.35 * (1 if k % 2 else -1)
        p = radius * np.array([math.cos(a) * math.cos(elev), math.sin(a) * math.cos(elev), math.sin(elev)])
        out.append(view_pose(p, *look_at(p, [0, 0, 0])))
    return out


def _cfg(**kw):
    base = dict(resolutions=(16, 64), channels=8, hidden=32, n_coarse=8, n_surface=16,
                surface_band=0.15, near=0.2, far=5.0, rays_per_step=256, mse_warmup=100,
                background=(0.95, 0.9, 0.3), device="cpu")
    base.update(kw)
    return NerfConfig(**base)


def _nerf_with(box_scene, poses, **kw):
    r = GroundTruthRenderer(box_scene, CAM)
    nerf = Nerf(BOX_LO, BOX_HI, _cfg(**kw))
    for k, X in enumerate(poses):
        rgb, depth = r.render(X)
        nerf.add_keyframe(Keyframe(rgb, depth, X, CAM.K, float(k), k))
    return nerf, r


def test_config_overrides_type_each_value_as_its_field_and_name_a_bad_one():
    assert config_overrides(["w_depth=5", "resolutions=64,256", "n_surface=8"]) == {
        "w_depth": 5.0, "resolutions": (64, 256), "n_surface": 8}
    assert isinstance(config_overrides(["n_surface=8"])["n_surface"], int)
    assert config_overrides(["focus_lo=-1,-2.5,0"]) == {"focus_lo": (-1.0, -2.5, 0.0)}  # empty default
    with pytest.raises(ValueError, match="w_dpth=5"):
        config_overrides(["w_dpth=5"])
    with pytest.raises(ValueError, match="'w_depth'"):
        config_overrides(["w_depth"])


def test_training_reaches_a_psnr_an_untrained_model_cannot(box_scene):
    torch.set_num_threads(1)
    nerf, r = _nerf_with(box_scene, _views(0.0, 2 * math.pi * 11 / 12, 12))
    held_out = _views(math.pi / 12, 2 * math.pi * 5 / 6, 4, radius=2.7)

    def score():
        vals = []
        for X in held_out:
            rgb, depth = r.render(X)
            vals.append(psnr(nerf.render(CAM, X, depth_guess=depth)["rgb"], rgb))
        return float(np.mean(vals))

    before = score()
    nerf.train(400)
    after = score()
    # Untrained, the field is uniform fog of one colour: ~10 dB on this image.  20 dB
    # needs the box's position, silhouette and the checker's two colours right.
    assert before < 14.0
    assert after > 20.0, (before, after)
    assert nerf.skipped_steps == 0


def test_unseen_side_is_more_uncertain_than_seen_side(box_scene):
    torch.set_num_threads(1)
    nerf, r = _nerf_with(box_scene, _views(0.0, math.radians(80), 8))  # only the +x side
    nerf.train(400)
    seen = view_pose([2.5, 0, 0.3], math.pi, -0.1)
    unseen = view_pose([-2.5, 0, 0.3], 0.0, -0.1)
    g_seen = r.render(seen)[1]
    g_unseen = r.render(unseen)[1]
    u, v = nerf.uncertainty_pixels(CAM, 1000)
    pick = lambda g: g[np.clip(np.rint(v).astype(int), 0, 39), np.clip(np.rint(u).astype(int), 0, 39)]
    u_seen, u_unseen = nerf.view_uncertainty(CAM, [seen, unseen],
                                             depth_guesses=[pick(g_seen), pick(g_unseen)])
    assert u_unseen > 2.0 * u_seen, (u_seen, u_unseen)


def test_two_runs_with_one_seed_give_identical_losses(box_scene):
    torch.set_num_threads(1)
    runs = []
    for _ in range(2):
        nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4), seed=7)
        runs.append(nerf.train(30))
    assert runs[0] == runs[1]
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4), seed=8)
    assert nerf.train(30) != runs[0]


def test_batches_draw_half_from_the_newest_keyframes_or_none_at_recent_zero(box_scene):
    """recent_keyframes 3 of 6 keyframes: half of a batch from the last three (the rest
    uniform over all); 0: every ray uniform over all (it used to raise: an empty range)."""
    for recent, newest_share in ((3, 0.75), (0, 0.5)):
        nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 6), recent_keyframes=recent)
        o, _, _, _ = nerf._batch(4000)
        origins = np.array([kf.X_WC[:3, 3] for kf in nerf.keyframes], np.float32)
        k = np.argmin(np.linalg.norm(o.numpy()[:, None, :] - origins[None], axis=2), axis=1)
        assert np.mean(k >= 3) == pytest.approx(newest_share, abs=0.03)
        assert math.isfinite(nerf.train_step())


def test_annealed_training_decays_the_rates_to_lr_end_and_restores_them(box_scene):
    torch.set_num_threads(1)
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4), seed=7)
    base = [g["lr"] for g in nerf.optimizer.param_groups]
    seen = []
    step = nerf.train_step
    nerf.train_step = lambda: (seen.append([g["lr"] for g in nerf.optimizer.param_groups]), step())[1]
    nerf.train(5, lr_end=0.1)
    assert seen[0] == pytest.approx(base)
    assert seen[-1] == pytest.approx([0.1 * b for b in base])
    assert seen[2] == pytest.approx([math.sqrt(0.1) * b for b in base])   # geometric
    assert [g["lr"] for g in nerf.optimizer.param_groups] == base
    assert nerf.iteration == 5
    seen.clear()   # decaying over the last 40% only: constant, then down to lr_end
    nerf.train(5, lr_end=0.1, decay_fraction=0.4)
    assert [x[0] / base[0] for x in seen] == pytest.approx([1, 1, 1, 1, 0.1])
    with pytest.raises(ValueError, match="decay_fraction"):
        nerf.train(3, lr_end=0.5, decay_fraction=0.0)
    # lr_end 1 is the plain loop: the same losses as train_step alone, seed for seed
    a, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4), seed=7)
    b, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4), seed=7)
    assert a.train(10, lr_end=1.0) == [b.train_step() for _ in range(10)]
    with pytest.raises(ValueError, match="lr_end"):
        a.train(3, lr_end=0.0)


def test_save_load_round_trip_gives_identical_renders(box_scene, tmp_path):
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4), seed=3)
    nerf.train(20)
    nerf.save(tmp_path / "m")
    back = Nerf.load(tmp_path / "m", BOX_LO, BOX_HI)
    X = _views(0.3, 0.0, 1)[0]
    a, b = nerf.render(CAM, X), back.render(CAM, X)
    assert np.array_equal(a["rgb"], b["rgb"]) and np.array_equal(a["variance"], b["variance"])
    assert back.iteration == nerf.iteration and len(back.keyframes) == 4
    # Training resumes identically (optimiser and random state restored).
    assert nerf.train(3) == back.train(3)


def test_batched_uncertainty_equals_one_view_at_a_time(box_scene):
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4))
    nerf.train(10)
    poses = _views(0.0, 2 * math.pi, 5)
    together = nerf.view_uncertainty(CAM, poses)
    alone = np.array([nerf.view_uncertainty(CAM, [X])[0] for X in poses])
    assert np.allclose(together, alone, rtol=1e-5)
    unweighted = Nerf(BOX_LO, BOX_HI, _cfg(weighted_uncertainty=False))
    unweighted.field.load_state_dict(nerf.field.state_dict())
    assert np.all(unweighted.view_uncertainty(CAM, poses) > together)


def _trained_query_rays(box_scene):
    """A NeRF trained briefly on four views, and the uncertainty pixels' rays of three
    other views with their query samples around a 3 m guess: (nerf, origins, dirs, z)."""
    from gainfield.nerf import camera_rays

    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4))
    nerf.train(60)
    u, v = nerf.uncertainty_pixels(CAM, 200)
    rays = [camera_rays(CAM, x, u, v) for x in _views(0.5, 2.0, 3, radius=3.5)]
    o, d = (torch.from_numpy(np.concatenate(a)) for a in zip(*rays))
    return nerf, o, d, sample_depths(torch.full((len(o),), 3.0), nerf.cfg, None)


def test_planning_variance_render_matches_the_full_render(box_scene):
    """render_variance (the planner's view uncertainty) skips the colour branch where the
    weight is below min_weight and reads no feature outside the box: at 0 it is the full
    render's weighted variance; at 1e-3 each ray is off by at most S * 1e-3 * max sigma^2."""
    nerf, o, d, z = _trained_query_rays(box_scene)
    with torch.no_grad():
        full = render_rays(nerf.field, o, d, z, nerf.background, True)
        exact = render_variance(nerf.field, o, d, z, 0.0)
        cheap = render_variance(nerf.field, o, d, z, 1e-3)
        rgb, var, rho = nerf.field(*(t.reshape(-1, 3) for t in (
            o[:, None] + z[..., None] * d[:, None], (d / d.norm(dim=1, keepdim=True))[:, None].expand(-1, z.shape[1], 3))))
    outside = ~((nerf.field.normalise(o[:, None] + z[..., None] * d[:, None]).abs() <= 1).all(-1))
    assert outside.any() and (full.weights < 1e-3).any()   # both shortcuts are exercised
    assert torch.allclose(exact, full.variance, rtol=1e-5, atol=1e-7)
    bound = z.shape[1] * 1e-3 * float(var.max())
    assert float((cheap - full.variance).abs().max()) <= bound
    assert not torch.equal(cheap, full.variance)


def test_query_render_skipping_light_samples_matches_the_full_render(box_scene, monkeypatch):
    """render_rays with min_weight (the query renders) runs the colour branch only at
    samples above it: depth, opacity and weights are exact, each ray's colour is off by at
    most S * min_weight, and at a threshold below every weight it is the full render.
    "Exact" to float32 rounding: the shortcut's trunk multiplies only the points inside the
    box, and a matrix product over another number of rows may round a density one ulp
    differently (measured: 9 of 14400 weights, by at most 4.5e-8), four orders of magnitude
    under what skipping a sample would change.  Torch's layers on both paths (the compiled
    query layers' own rounding: test_compiled_query_density_and_colour_are_torchs_layers)."""
    monkeypatch.setattr(TriPlaneField, "_compiled_query", lambda self, x: False)
    nerf, o, d, z = _trained_query_rays(box_scene)
    with torch.no_grad():
        full = render_rays(nerf.field, o, d, z, nerf.background, True)
        cheap = render_rays(nerf.field, o, d, z, nerf.background, True, min_weight=1e-3)
        tiny = render_rays(nerf.field, o, d, z, nerf.background, True, min_weight=1e-30)
    assert (full.weights < 1e-3).any() and (full.weights > 1e-3).any()   # both paths exercised
    assert torch.allclose(cheap.weights, full.weights, rtol=0, atol=2e-7)
    assert torch.allclose(cheap.opacity, full.opacity, rtol=0, atol=2e-6)
    assert torch.allclose(cheap.depth, full.depth, rtol=1e-6, atol=1e-6)
    bound = z.shape[1] * 1e-3
    err = (cheap.rgb - full.rgb).abs().max()
    assert 0 < float(err) <= bound, float(err)
    assert torch.allclose(tiny.rgb, full.rgb, atol=1e-6)
    assert torch.allclose(tiny.variance, full.variance, rtol=1e-5, atol=1e-7)
    # with gradients (training) the path is the full one whatever min_weight says
    train = render_rays(nerf.field, o, d, z, nerf.background, True, min_weight=1e-3)
    assert torch.allclose(train.rgb.detach(), full.rgb, atol=1e-6)


def test_fused_query_render_is_the_torch_render(box_scene):
    """The compiled query render (one pass a ray: its own sample depths, early stop once the
    transmittance is below min_weight) gives what render_rays gives at the same samples with
    the same min_weight: the colour and variance to float32 rounding plus the background's
    share of the opacity it stops short of (< min_weight), the opacity within min_weight, the
    depth within min_weight x far over the opacity; with a min_weight below every weight, the
    full render."""
    import dataclasses

    nerf, o, d, _ = _trained_query_rays(box_scene)
    n = len(o)
    guess = torch.full((n,), 3.0)
    guess[::4] = float("inf")                 # no guess: every sample stratified
    guess[1::4] = 0.05                        # a band clipped at the near plane
    for mw in (1e-2, 1e-30):
        cfg = dataclasses.replace(nerf.cfg, n_coarse=12, n_surface=20, render_min_weight=mw)
        z = sample_depths(guess, cfg, None)
        with torch.no_grad():
            ref = render_rays(nerf.field, o, d, z, nerf.background, True, min_weight=mw)
            full = render_rays(nerf.field, o, d, z, nerf.background, True)
            rgb, depth, var, opacity = nerf.field.render_query(o, d, guess, cfg, nerf.background)
            rgb0, depth0, var0, opacity0 = nerf.field.render_query(o, d, guess, cfg, nerf.background,
                                                                   color=False)
        if mw == 1e-2:
            assert (full.opacity > 1 - mw).any() and (full.opacity < 0.5).any()  # stops, and not
            assert float((opacity - full.opacity).abs().max()) > 1e-6               # where it stopped
        assert float((opacity - ref.opacity).abs().max()) <= mw + 2e-6
        assert float((rgb - ref.rgb).abs().max()) <= mw + 2e-6
        assert torch.allclose(var, ref.variance, rtol=1e-4, atol=1e-7)
        seen = opacity > 0.5
        bound = 2.0 * mw * cfg.far / opacity[seen] + 1e-5
        assert bool(((depth[seen] - ref.depth[seen]).abs() <= bound).all())
        assert torch.equal(depth0, depth) and torch.equal(opacity0, opacity)   # colour off
        assert torch.allclose(rgb0, (1 - opacity)[:, None] * nerf.background, atol=1e-6)
        assert torch.all(var0 == 0)
    assert torch.allclose(rgb, full.rgb, atol=2e-6) and torch.allclose(opacity, full.opacity, atol=2e-6)


def test_median_depth_is_where_the_accumulated_weight_reaches_one_half(box_scene):
    """median_depth on known weights (a faint layer in front of a wall: the expected depth
    is pulled forward, the median is the wall's), and the compiled render's median equals
    torch's at the same samples (the first sample at which the running weight reaches 0.5;
    inf on the compiled pass where the opacity stays below one half, which a render reports
    as no surface)."""
    import dataclasses

    from gainfield.nerf import median_depth

    z = torch.tensor([[1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 4.0]])
    w = torch.tensor([[0.3, 0.0, 0.7, 0.0], [0.0, 0.5, 0.5, 0.0], [0.1, 0.1, 0.1, 0.0]])
    assert median_depth(w, z).tolist() == [3.0, 2.0, 4.0]
    assert float((w[0] * z[0]).sum()) < 2.5                       # the expected depth: pulled
    nerf, o, d, _ = _trained_query_rays(box_scene)
    guess = torch.full((len(o),), 3.0)
    guess[::3] = float("inf")
    cfg = dataclasses.replace(nerf.cfg, n_coarse=12, n_surface=20, render_min_weight=1e-30)
    with torch.no_grad():
        ref = render_rays(nerf.field, o, d, sample_depths(guess, cfg, None), nerf.background, True)
        _, mean, _, opacity = nerf.field.render_query(o, d, guess, cfg, nerf.background)
        _, med, _, opacity_m = nerf.field.render_query(o, d, guess, cfg, nerf.background, median=True)
    assert torch.equal(opacity, opacity_m)
    seen = opacity > 0.5 + 1e-4                                    # off the rounding of a tie
    assert int(seen.sum()) > 30 and (~seen).any()
    want = median_depth(ref.weights, ref.z)
    assert float((med[seen] - want[seen]).abs().max()) < 1e-5
    assert not torch.equal(med[seen], mean[seen])
    assert bool(torch.isinf(med[opacity < 0.5 - 1e-4]).all())


def test_render_reports_the_median_depth_on_both_paths(box_scene):
    """Nerf.render(depth="median") on the compiled pass and on torch's: the same depths, the
    same pixels without a surface as the expected depth's; an unknown depth is refused."""
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4))
    nerf.train(60)
    X = _views(0.4, 0.0, 1, radius=3.0)[0]
    mean = nerf.render(CAM, X)
    fused, torch_path = nerf.render(CAM, X, depth="median"), nerf.render(CAM, X, depth="median", compiled=False)
    assert np.array_equal(np.isfinite(fused["depth"]), np.isfinite(mean["depth"]))
    assert np.array_equal(fused["rgb"], mean["rgb"])
    both = np.isfinite(fused["depth"]) & np.isfinite(torch_path["depth"])
    assert both.mean() > 0.99 * np.isfinite(fused["depth"]).mean() > 0.1
    assert np.median(np.abs(fused["depth"][both] - torch_path["depth"][both])) < 1e-3
    with pytest.raises(ValueError, match="depth must be one of expected, median, got 'mode'"):
        nerf.render(CAM, X, depth="mode")


def test_query_renders_sample_with_the_query_strata(box_scene):
    """Nerf.render samples with query_coarse / query_surface strata (0: the training's), on
    the compiled pass and on torch's alike."""
    import dataclasses

    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4))
    nerf.train(60)
    X = _views(0.4, 0.0, 1, radius=3.0)[0]
    nerf.cfg = dataclasses.replace(nerf.cfg, query_coarse=0, query_surface=0)
    assert (nerf.query_config().n_coarse, nerf.query_config().n_surface) == (nerf.cfg.n_coarse,
                                                                              nerf.cfg.n_surface)
    train_strata = nerf.render(CAM, X)
    nerf.cfg = dataclasses.replace(nerf.cfg, query_coarse=32, query_surface=24)
    fused, torch_path = nerf.render(CAM, X), nerf.render(CAM, X, compiled=False)
    assert np.isfinite(fused["depth"]).mean() > 0.1
    assert np.abs(fused["rgb"].astype(int) - torch_path["rgb"].astype(int)).max() <= 1
    both = np.isfinite(fused["depth"]) & np.isfinite(torch_path["depth"])
    assert both.mean() > 0.99 * np.isfinite(fused["depth"]).mean()
    assert np.abs(fused["depth"][both] - torch_path["depth"][both]).max() < 1e-2
    assert not np.array_equal(fused["rgb"], train_strata["rgb"])


def test_query_render_skips_only_the_density_grids_empty_cells(box_scene):
    """With the density grid (occupancy_voxel), a query render skips the samples in cells
    whose eight nodes are all below render_skip_density: at the default nearly every pixel
    is the unskipped render's, and at a density above every node everything is skipped
    (the background alone)."""
    import dataclasses

    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4), occupancy_voxel=0.1)
    nerf.train(60)
    X = _views(0.4, 0.0, 1, radius=3.0)[0]
    full = dataclasses.replace(nerf.cfg, render_skip_density=0.0)
    skip = dataclasses.replace(nerf.cfg, render_skip_density=1e-3)
    everything = dataclasses.replace(nerf.cfg, render_skip_density=1e9)
    out = {}
    for name, cfg in (("full", full), ("skip", skip), ("everything", everything)):
        nerf.cfg = cfg
        out[name] = nerf.render(CAM, X)
    assert np.isfinite(out["full"]["depth"]).mean() > 0.1
    diff = np.abs(out["full"]["rgb"].astype(int) - out["skip"]["rgb"].astype(int)).max(axis=-1)
    assert (diff > 2).mean() < 1e-3
    bg = np.round(np.array(nerf.cfg.background) * 255).astype(int)
    assert np.all(np.abs(out["everything"]["rgb"].astype(int) - bg) <= 1)
    assert not np.isfinite(out["everything"]["depth"]).any()


def test_a_depth_only_render_has_the_depth_of_the_full_render(box_scene):
    """render(..., color=False) (the per-step curve's meshes) skips the colour branch: the
    depth is the full render's to the bit, the colour only the background over the
    transparent part."""
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4))
    nerf.train(60)
    X = _views(0.4, 0.0, 1, radius=3.0)[0]
    full, depth_only = nerf.render(CAM, X), nerf.render(CAM, X, color=False)
    assert np.isfinite(full["depth"]).mean() > 0.1   # a surface in the view
    assert np.array_equal(full["depth"], depth_only["depth"])
    assert not np.array_equal(full["rgb"], depth_only["rgb"])
    assert np.all(depth_only["variance"] == 0)


def test_query_features_equal_the_training_features(box_scene):
    """Torch's path (GPUs): big no-grad batches read each level's three planes in one stacked
    grid_sample: the same features as the per-plane path that training differentiates."""
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 2))
    xn = torch.rand(70000, 3) * 2 - 1
    for _ in range(2):   # and again after training (the fused optimiser updates the planes in
        #                   place without bumping their version: nothing may be cached on it)
        train_path = nerf.field.features(xn, compiled=False).detach()
        with torch.no_grad():
            query_path = nerf.field.features(xn, compiled=False)
        assert torch.allclose(query_path, train_path, atol=1e-6)
        nerf.train(3)


def test_compiled_plane_reads_and_their_gradient_are_grid_samples():
    """The CPU's compiled reads (gainfield.plane_sample) against torch's grid_sample, inside
    the box, on its faces and beyond them (border padding clamps), values and gradients."""
    from gainfield.nerf import TriPlaneField

    g = torch.Generator().manual_seed(1)
    field = TriPlaneField(BOX_LO, BOX_HI, _cfg(resolutions=(5, 16)), g)
    xn = torch.rand(3000, 3, generator=g) * 2.6 - 1.3
    xn[:8] = torch.tensor([[1, 1, 1], [-1, -1, -1], [1, -1, 0], [0, 0, 0],
                           [0.999999, -0.999999, 0.5], [2, -3, 1], [-1.0001, 1.0001, 0], [0.2, 0.2, -1]])
    weights = torch.randn(len(xn), 16, generator=g)
    grads = {}
    for compiled in (True, False):
        for p in field.planes:
            p.grad = None
        out = field.features(xn, compiled=compiled)
        (out * weights).sum().backward()
        grads[compiled] = (out.detach(), [p.grad.clone() for p in field.planes])
    (a, ga), (b, gb) = grads[True], grads[False]
    assert torch.allclose(a, b, atol=1e-6)
    for x, y in zip(ga, gb):
        assert torch.allclose(x, y, atol=1e-4, rtol=1e-5) and x.abs().max() > 1.0
    with torch.no_grad():
        assert torch.allclose(field.features(xn), b, atol=1e-6)


def test_compiled_query_density_and_colour_are_torchs_layers(box_scene):
    """Queries on the CPU take the density and the colour branch from the plane features by
    compiled passes (gainfield.plane_sample): torch's layers' values to float32 rounding, the
    same mask, and a render within one colour level of torch's path."""
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4), seed=2)
    nerf.train(30)
    field = nerf.field
    g = torch.Generator().manual_seed(4)
    x = torch.rand(20000, 3, generator=g) * 3.4 - 1.7          # some outside the box
    d = torch.nn.functional.normalize(torch.randn(20000, 3, generator=g), dim=1)
    with torch.no_grad():
        assert field._compiled_query(x)
        rho, feats, inside = field.density_and_features(x)
        rho_t, h_t, inside_t = field.density_and_hidden(x)
        assert torch.equal(inside, inside_t) and (~inside).any() and inside.any()
        assert torch.allclose(rho, rho_t, rtol=1e-5, atol=1e-6)
        assert torch.allclose(field.hidden(feats), h_t, atol=1e-5)
        rgb, var = field.color_from_features(feats, d[inside])
        rgb_t, var_t = field.color_and_variance(h_t, d[inside])
        assert torch.allclose(rgb, rgb_t, atol=1e-6) and torch.allclose(var, var_t, rtol=1e-5, atol=1e-6)
    assert not field._compiled_query(x)                         # training: torch's layers
    X = _views(0.3, 0.0, 1)[0]
    fast = nerf.render(CAM, X)
    original = TriPlaneField._compiled_query
    try:
        TriPlaneField._compiled_query = lambda self, x: False
        slow = nerf.render(CAM, X)
    finally:
        TriPlaneField._compiled_query = original
    assert np.abs(fast["rgb"].astype(int) - slow["rgb"].astype(int)).max() <= 1
    assert np.allclose(fast["depth"], slow["depth"], atol=1e-4, equal_nan=True)
    assert np.allclose(fast["variance"], slow["variance"], rtol=1e-4, atol=1e-6)


def test_compiled_plane_gradient_does_not_depend_on_the_row_bands():
    from gainfield import plane_sample

    rng = np.random.default_rng(0)
    n = 5000
    u, v = (rng.uniform(-1.2, 1.2, n).astype(np.float32) for _ in range(2))
    grad_out = rng.standard_normal((n, 12)).astype(np.float32)
    sums = []
    for bands in (1, 2, 3, 7):
        grad = np.zeros((9, 13, 4), np.float32)
        plane_sample.backward(grad_out, 8, u, v, grad, bands)
        sums.append(grad)
    assert all(np.array_equal(sums[0], s) for s in sums[1:]) and np.abs(sums[0]).max() > 1.0


def test_a_model_saved_with_planes_channels_first_loads_into_todays_layout(box_scene, tmp_path):
    """Models saved before the planes were stored (1, H, W, C) kept them (1, C, H, W): they
    load (Adam's moments too), render and train on as the model did."""
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4), seed=3)
    nerf.train(20)
    nerf.save(tmp_path / "m")
    state = torch.load(tmp_path / "m" / "nerf.pt", weights_only=False)
    for i in range(6):
        state["field"][f"planes.{i}"] = state["field"][f"planes.{i}"].permute(0, 3, 1, 2).contiguous()
        for key in ("exp_avg", "exp_avg_sq"):
            state["optimizer"]["state"][i][key] = state["optimizer"]["state"][i][key].permute(0, 3, 1, 2).contiguous()
    torch.save(state, tmp_path / "m" / "nerf.pt")
    back = Nerf.load(tmp_path / "m", BOX_LO, BOX_HI)
    X = _views(0.3, 0.0, 1)[0]
    assert np.array_equal(nerf.render(CAM, X)["rgb"], back.render(CAM, X)["rgb"])
    assert nerf.train(3) == back.train(3)
    state["field"]["planes.0"] = state["field"]["planes.0"][:, :, :-1]
    torch.save(state, tmp_path / "m" / "nerf.pt")
    with pytest.raises(ValueError, match="nerf.pt: a plane of shape"):
        Nerf.load(tmp_path / "m", BOX_LO, BOX_HI)


def test_focus_warp_gives_the_focus_box_its_share_of_each_axis_continuously():
    from gainfield.nerf import TriPlaneField

    lo, hi = np.array([-6.0, -6.0, -1.0]), np.array([6.0, 6.0, 5.0])
    cfg = _cfg(focus_share=0.7, focus_lo=(-2.0, -3.0, -1.0), focus_hi=(2.0, 1.0, 4.0))
    f = TriPlaneField(lo, hi, cfg, torch.Generator().manual_seed(0))
    x = torch.linspace(-1.0, 1.0, 20001)[:, None].expand(-1, 3).contiguous()
    t = f.plane_coords(x)
    assert torch.allclose(t[0], torch.full((3,), -1.0)) and torch.allclose(t[-1], torch.ones(3))
    assert (t[1:] >= t[:-1]).all()                         # monotone
    for kink in (f.focus_a, f.focus_b):                   # continuous: no jump at the kinks
        near = torch.stack([kink - 1e-5, kink + 1e-5])
        assert (f.plane_coords(near)[1] - f.plane_coords(near)[0]).abs().max() < 1e-4
    # x: the focus box (4 of 12 m) takes 70% of the plane; y the same from an off-centre box;
    # z: its focus part (5 of 6 m, from the box's floor) already has more than 70%: uniform.
    ends = f.plane_coords(f.normalise(torch.tensor([[-2.0, -3.0, -1.0], [2.0, 1.0, 4.0]])))
    share = (ends[1] - ends[0]) / 2.0
    assert torch.allclose(share[:2], torch.tensor([0.7, 0.7]), atol=1e-6)
    z = f.normalise(torch.tensor([[0.0, 0.0, 0.3]]))[:, 2]
    assert torch.allclose(f.plane_coords(torch.tensor([[0.0, 0.0, float(z)]]))[0, 2], z, atol=1e-6)
    # Without a share (the default) the coordinates are the normalised ones, bit for bit.
    plain = TriPlaneField(lo, hi, _cfg(focus_lo=cfg.focus_lo, focus_hi=cfg.focus_hi),
                          torch.Generator().manual_seed(0))
    assert plain.plane_coords(x) is x
    # A focus box that already has the share on every axis (a room filling its field): no warp.
    assert not TriPlaneField(lo, hi, _cfg(focus_share=0.7, focus_lo=(-5.0, -5.0, -1.0), focus_hi=(5.0, 5.0, 5.0)),
                             torch.Generator().manual_seed(0)).warped
    with pytest.raises(ValueError, match="focus box"):
        TriPlaneField(lo, hi, _cfg(focus_share=0.7, focus_lo=(7.0, 0.0, 0.0), focus_hi=(8.0, 1.0, 1.0)),
                      torch.Generator().manual_seed(0))


def test_a_focused_field_trains_saves_and_loads_with_its_warp(box_scene, tmp_path):
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4), seed=3, focus_share=0.6,
                         focus_lo=(-0.6, -0.6, -0.6), focus_hi=(0.6, 0.6, 0.6))
    assert nerf.field.warped
    losses = nerf.train(20)
    assert len(losses) == 20 and np.isfinite(losses).all()
    nerf.save(tmp_path / "m")
    back = Nerf.load(tmp_path / "m", BOX_LO, BOX_HI)
    assert back.field.warped and back.cfg.focus_lo == (-0.6, -0.6, -0.6)
    X = _views(0.3, 0.0, 1)[0]
    assert np.array_equal(nerf.render(CAM, X)["rgb"], back.render(CAM, X)["rgb"])


@pytest.mark.parametrize("compiled", [True, False])
def test_tv_gradient_is_autograds_gradient_of_the_total_variation(compiled):
    g = torch.Generator().manual_seed(0)
    planes = [torch.nn.Parameter(torch.randn(1, h, w, 3, generator=g)) for h, w in ((5, 7), (16, 16))]
    data = [torch.randn(p.shape, generator=g) for p in planes]
    weight = 0.3
    tv = sum(((p[:, 1:] - p[:, :-1]) ** 2).mean() + ((p[:, :, 1:] - p[:, :, :-1]) ** 2).mean()
             for p in planes)
    (sum((p * d).sum() for p, d in zip(planes, data)) + weight * tv).backward()
    expected = [p.grad.clone() for p in planes]
    for p, d in zip(planes, data):
        p.grad = d.clone()              # the data term's gradient, then the TV's added to it
    value = add_tv_gradient(planes, weight, compiled=compiled)
    assert value == pytest.approx(float(tv.detach()), rel=1e-6)
    for p, e in zip(planes, expected):
        assert torch.allclose(p.grad, e, atol=1e-6)
    fresh = torch.nn.Parameter(planes[0].detach().clone())   # no gradient yet: the TV's alone
    add_tv_gradient([fresh], weight, compiled=compiled)
    assert torch.allclose(fresh.grad, expected[0] - data[0], atol=1e-6)


def test_non_finite_loss_is_skipped_and_model_untouched(box_scene):
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4))
    nerf.train(2)
    with torch.no_grad():
        nerf.field.density_head.bias.fill_(float("nan"))  # poison the model: loss is NaN
    state = {k: v.clone() for k, v in nerf.field.state_dict().items()}
    iteration = nerf.iteration
    loss = nerf.train_step()
    assert not math.isfinite(loss) and nerf.skipped_steps == 1
    assert nerf.iteration == iteration, "a skipped step is not an iteration"
    after = nerf.field.state_dict()
    for k in state:  # no parameter was touched by the skipped step
        assert torch.allclose(after[k], state[k], equal_nan=True), k


def test_sampler_puts_samples_around_the_guess():
    cfg = _cfg()
    z = sample_depths(torch.tensor([2.0, float("inf")]), cfg, None)
    assert z.shape == (2, 24)
    assert torch.all(z[:, 1:] >= z[:, :-1])
    near_guess = ((z[0] > 1.85) & (z[0] < 2.15)).sum()
    assert near_guess >= 16
    assert z[1].min() >= cfg.near and z[1].max() <= cfg.far


def test_trainer_system_ingests_keyframes_and_trains(box_scene):
    r = GroundTruthRenderer(box_scene, CAM)
    trainer = NerfTrainer(lambda: Nerf(BOX_LO, BOX_HI, _cfg()), period=0.5, iterations=5)
    ctx = trainer.CreateDefaultContext()
    log = KeyframeLog()
    trainer.keyframes_input.FixValue(ctx, Handle(log, 0))
    ctx.SetDiscreteState(trainer.EvalUniquePeriodicDiscreteUpdate(ctx))
    assert trainer.GetOutputPort("training_stats").Eval(ctx)[1] == 0  # nothing to train on
    X = _views(0.0, 0.0, 1)[0]
    rgb, depth = r.render(X)
    log.append(Keyframe(rgb, depth, X, CAM.K, 0.0, 0))
    trainer.keyframes_input.FixValue(ctx, Handle(log, 1))
    ctx.SetDiscreteState(trainer.EvalUniquePeriodicDiscreteUpdate(ctx))
    stats = trainer.GetOutputPort("training_stats").Eval(ctx)
    assert stats[0] == 1 and stats[1] == 5 and np.isfinite(stats[2])
    handle = trainer.GetOutputPort("nerf_field").Eval(ctx)
    assert handle.version == 5 and handle.obj is trainer.nerf


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_render_depth_search_on_the_density_grid_finds_a_known_slab(axis):
    """A slab of high density 1 m along one axis from a camera looking along it: the
    depth search on the density grid and the one by direct queries both find it, within
    a grid voxel (an x/z swap in the grid's axis order would miss it on two axes)."""
    def slab(x):
        return torch.where((x[:, axis] - 1.0).abs() < 0.05, torch.full_like(x[:, 0], 200.0),
                           torch.zeros_like(x[:, 0]))

    depths = {}
    for voxel in (0.0, 0.04):
        nerf = Nerf(BOX_LO, BOX_HI, _cfg(occupancy_voxel=voxel, near=0.1, far=4.0))
        nerf.field.density = slab
        o = torch.zeros(16, 3)
        o[:, axis] = -0.5
        d = torch.zeros(16, 3)
        d[:, axis] = 1.0
        d[:, (axis + 1) % 3] = torch.linspace(-0.2, 0.2, 16)  # unit along the axis: depth is t
        depths[voxel] = nerf._own_depth(o, d, torch.full((16,), float("inf")))
    assert torch.all((depths[0.0] - 1.45).abs() < 0.1), depths[0.0]   # 48 queries: ~8 cm strata
    assert torch.all((depths[0.04] - 1.45).abs() < 0.05), depths[0.04]
    empty = Nerf(BOX_LO, BOX_HI, _cfg(occupancy_voxel=0.04))
    empty.field.density = lambda x: torch.zeros_like(x[:, 0])
    miss = empty._own_depth(o, d, torch.full((16,), 7.0))
    assert torch.all(miss == 7.0), "no surface: the guess stands"


def test_grid_depth_search_that_stops_early_is_the_full_search(box_scene):
    """The density-grid search reads a ray in chunks and stops at the first opacity of
    one half or where the ray leaves the grid's reach; on a trained field and rays that hit
    the cube, miss it, start outside the box and leave it, it returns what one cumulative
    sum over every sample returns, in torch and in the compiled loop (the CPU's default)."""
    import dataclasses

    from gainfield.nerf import camera_rays

    torch.set_num_threads(1)
    nerf, _ = _nerf_with(box_scene, _views(0.0, math.pi, 4), occupancy_voxel=0.05, far=6.0)
    nerf.train(40)
    u, v = np.meshgrid(np.arange(0, 40, 2.0), np.arange(0, 40, 2.0))
    rays = [camera_rays(CAM, X, u.ravel(), v.ravel()) for X in _views(0.3, 2.0, 3, radius=2.2)]
    outside = view_pose(np.array([2.0, 0.0, 0.5]), *look_at([2.0, 0.0, 0.5], [6.0, 1.0, 0.5]))
    rays.append(camera_rays(CAM, outside, u.ravel(), v.ravel()))      # from outside the box, away
    o, d = (torch.from_numpy(np.concatenate(a)) for a in zip(*rays))
    guess = torch.full((len(o),), 1.234)
    cfg = dataclasses.replace(nerf.cfg, n_coarse=nerf.cfg.occupancy_samples, n_surface=0)
    z = sample_depths(torch.full_like(guess, float("inf")), cfg, None)
    with torch.no_grad():
        rho = nerf._grid_density((o[:, None, :] + z[..., None] * d[:, None, :]).reshape(-1, 3)).view(z.shape)
        deltas = torch.cat([z[:, 1:] - z[:, :-1], torch.full_like(z[:, :1], 1e-3)], dim=1) * d.norm(dim=1, keepdim=True)
        opacity = 1.0 - torch.exp(-torch.cumsum(rho * deltas, dim=1))
        idx = torch.searchsorted(opacity.contiguous(), torch.full_like(opacity[:, :1], 0.5)).clamp(max=z.shape[1] - 1)
        full = torch.where(opacity[:, -1] > 0.5, torch.gather(z, 1, idx)[:, 0], guess)
        early = nerf._own_depth(o, d, guess)
        in_torch = nerf._march_grid(o, d, z, guess, compiled=False)
        compiled = nerf._march_grid(o, d, z, guess, compiled=True)
    hits = opacity[:, -1] > 0.5
    assert 0.1 < float(hits.float().mean()) < 0.9, "both hits and misses exercised"
    assert torch.equal(early, full)
    assert torch.equal(in_torch, full) and torch.equal(compiled, full)
    assert torch.all(early[-len(u.ravel()):] == 1.234), "rays leaving the box keep the guess"


def test_density_grid_is_rebuilt_when_the_model_changes(box_scene):
    nerf, _ = _nerf_with(box_scene, _views(0.0, 0.5, 2), occupancy_voxel=0.1)
    g0 = nerf.density_grid().clone()
    assert nerf.density_grid() is nerf.density_grid()  # cached while unchanged
    nerf.train(3)
    g1 = nerf.density_grid()
    assert g1.shape == g0.shape and not torch.equal(g0, g1)
    lo, hi = nerf.field.lo, nerf.field.hi
    node = lo + (hi - lo) * torch.tensor([0.5, 0.25, 0.75])
    n = torch.tensor(g1.shape[2:][::-1])  # (Nx, Ny, Nz)
    idx = torch.round((node - lo) / (hi - lo) * (n - 1)).long()
    exact = lo + (hi - lo) * idx / (n - 1)
    assert float(g1[0, 0, idx[2], idx[1], idx[0]]) == pytest.approx(
        float(nerf.field.density(exact[None]).detach()[0]), rel=1e-4, abs=1e-5)


def test_density_mesh_is_the_iso_surface_of_a_known_field():
    """A field whose density falls linearly from 40 / m at the centre to 0 at 1 m: the
    default level ln 2 / 0.05 = 13.9 lies at r = 1 - 13.9 / 40 = 0.653 m, and marching
    cubes finds it within a tenth of the grid step; a field that never reaches the level
    gives an empty mesh (the indoor failure that made fused depth the default)."""
    nerf = Nerf(BOX_LO, BOX_HI, _cfg())
    nerf.field.density = lambda x: torch.clamp(40.0 * (1.0 - torch.linalg.norm(x, dim=1)), min=0.0)
    mesh = nerf.mesh(BOX_LO, BOX_HI, 0.05)
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert len(mesh.faces) > 1000
    assert np.abs(r - (1 - math.log(2) / 0.05 / 40)).max() < 0.005
    assert nerf.mesh(BOX_LO, BOX_HI, 0.05, level=20.0).vertices.shape[0] > 0
    assert np.linalg.norm(nerf.mesh(BOX_LO, BOX_HI, 0.05, level=20.0).vertices, axis=1).mean() \
        == pytest.approx(0.5, abs=0.005)
    nerf.field.density = lambda x: torch.full((len(x),), 5.0)
    assert len(nerf.mesh(BOX_LO, BOX_HI, 0.05).faces) == 0

