"""The evaluation protocol: metric definitions on shapes with known answers, the crop rule,
the validation/test split, the seen fraction and the fine-TSDF reference."""

import math
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from gainfield.camera import CameraModel
from gainfield.evaluation import evenly_spaced, seen_fraction, summary
from gainfield.keyframe import Keyframe
from gainfield.metrics import SurfaceEvaluator, surface_metrics

ROOT = Path(__file__).resolve().parent.parent


class _Config:
    def __init__(self, threshold):
        self.completion_threshold = threshold


class StandInScene:
    """The part of a Scene the surface protocol reads: a mesh and an evaluation box.  It has
    no flight volume, so its evaluators score the whole surface (``observable=False``)."""

    def __init__(self, mesh, lo, hi, threshold=0.01):
        self.name = "stand-in"
        self._mesh = mesh
        self._lo, self._hi = np.asarray(lo, float), np.asarray(hi, float)
        self.config = _Config(threshold)
        self._proximity = trimesh.proximity.ProximityQuery(mesh)

    def evaluation_bounds(self):
        return self._lo, self._hi

    def ground_truth_mesh(self):
        return self._mesh

    def distance_to_surface(self, points):
        return self._proximity.on_surface(np.atleast_2d(points))[1]


def test_plane_with_a_floater_known_asymmetric_answer():
    """Ground truth: a 1 cm grid of 100 x 100 points on [0, 0.99]^2 at z = 0.  The
    reconstruction: its x < 0.5 half (5000 points) and 100 points 0.1 m above grid points
    of that half.  By hand: accuracy = 100 * 0.1 / 5100; completion = (sum over the 50
    missing columns of 0.01 k, k = 1..50) / 100 = 12.75 / 100 = 0.1275 m; C.R. at 1.1 cm =
    (50 present columns + the column at 1 cm) / 100 = 0.51.  Swapping the two
    nearest-neighbour directions swaps accuracy and completion; a C.R. over the
    reconstructed points would read 5000 / 5100."""
    g = np.arange(100) * 0.01
    X, Y = np.meshgrid(g, g, indexing="ij")
    gt = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    half = gt[gt[:, 0] < 0.5 - 1e-9]
    floaters = half[::50][:100] + [0.0, 0.0, 0.1]
    assert len(half) == 5000 and len(floaters) == 100
    rec = np.concatenate([half, floaters])
    m = surface_metrics(rec, gt, threshold=0.011)
    assert m.accuracy == pytest.approx(100 * 0.1 / 5100, rel=1e-9)
    assert m.completion == pytest.approx(0.1275, rel=1e-9)
    assert m.completion_ratio == pytest.approx(0.51, abs=1e-12)
    assert m.num_reconstructed == 5100 and m.num_ground_truth == 10000


def test_sphere_against_shifted_sphere_known_answer():
    """A sphere shifted by delta along x: a point with normal n lies delta |n_x| (first
    order) from the other sphere, and n_x is uniform on [-1, 1] over a sphere
    (Archimedes), so accuracy = completion = delta / 2 and the completion ratio at
    threshold tau is tau / delta."""
    r, delta = 0.5, 0.1
    gt_mesh = trimesh.creation.icosphere(subdivisions=6, radius=r)
    rec_mesh = gt_mesh.copy()
    rec_mesh.apply_translation((delta, 0.0, 0.0))
    scene = StandInScene(gt_mesh, [-1.0, -1.0, -1.0], [1.0, 1.0, 1.0], threshold=0.05)
    ev = SurfaceEvaluator(scene, count=60_000, seed=0, observable=False)
    m = ev.score(rec_mesh)
    # second-order terms (r - sqrt(r^2 - delta^2 ...)) and sampling add ~2 mm
    assert m.accuracy == pytest.approx(delta / 2, abs=0.004)
    assert m.completion == pytest.approx(delta / 2, abs=0.004)
    assert m.completion_ratio == pytest.approx(0.05 / delta, abs=0.03)
    ceiling = ev.ceiling()
    assert ceiling.accuracy < 0.004 and ceiling.completion < 0.004
    assert ceiling.completion_ratio > 0.99  # 5 cm threshold against ~3 mm spacing


def test_crop_rule_scores_a_floor_against_the_whole_ground_truth():
    """The evaluation box starts 2 cm above a ground plane.  A reconstructed floor 3 cm
    above the ground lies in the box: it is 3 cm from the (uncropped) ground truth.
    Cropping the ground truth as well would measure it to the wall, ~0.5 m on average."""
    ground = trimesh.creation.box(extents=(4.0, 4.0, 1e-4))
    wall = trimesh.creation.box(extents=(0.02, 2.0, 1.0))
    wall.apply_translation((0.0, 0.0, 0.5))
    gt = trimesh.util.concatenate([ground, wall])
    scene = StandInScene(gt, [-1.0, -1.0, 0.02], [1.0, 1.0, 1.2], threshold=0.01)
    ev = SurfaceEvaluator(scene, count=60_000, seed=0, observable=False)
    floor = trimesh.creation.box(extents=(2.0, 2.0, 1e-4))
    floor.apply_translation((0.0, 0.0, 0.03))
    rec = trimesh.util.concatenate([floor, wall])
    m = ev.score(rec)
    assert m.accuracy < 0.03, m  # the floor's 3 cm averaged with the exact wall
    rec_floor_only = ev.sample(floor)
    d = surface_metrics(rec_floor_only.points[rec_floor_only.inside], ev.gt.points, 0.01)
    assert d.accuracy == pytest.approx(0.03, abs=0.002)
    # and the ground truth itself reads as (nearly) perfect
    assert ev.ceiling().accuracy < 0.005


def test_far_floater_is_measured_to_the_exact_surface():
    """A reconstructed point beyond the sampling margin is measured to the true mesh, not
    to the nearest sample inside the grown box."""
    plane = trimesh.creation.box(extents=(10.0, 10.0, 1e-4))
    scene = StandInScene(plane, [-0.5, -0.5, -0.5], [0.5, 0.5, 0.5])
    ev = SurfaceEvaluator(scene, count=20_000, seed=0, observable=False)
    floater = trimesh.creation.box(extents=(0.1, 0.1, 1e-4))
    floater.apply_translation((0.0, 0.0, 0.4))
    m = ev.score(floater)
    assert m.accuracy == pytest.approx(0.4, abs=0.01)


def test_summary_and_evenly_spaced():
    s = summary([1.0, 2.0, 3.0, float("inf")])
    assert s["count"] == 3 and s["mean"] == 2.0 and s["std"] == 1.0
    assert s["sem"] == pytest.approx(1 / math.sqrt(3))
    assert evenly_spaced(100, 5) == [0, 25, 50, 74, 99]
    assert evenly_spaced(3, 0) == [0, 1, 2]


def test_seen_fraction_of_a_plane_under_a_downward_camera():
    """A 90-degree camera 1 m above a plane sees a 2 x 2 m square of it: a quarter of a
    4 x 4 m plane.  A keyframe whose depth says something 0.5 m in front blocks the view."""
    cam = CameraModel(64, 64, math.pi / 2)
    X_WC = np.eye(4)
    X_WC[:3, :3] = np.diag([1.0, -1.0, -1.0])  # +z forward = down
    X_WC[2, 3] = 1.0
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.uniform(-2, 2, (40_000, 2)), np.zeros((40_000, 1))], axis=1)
    rgb = np.zeros((64, 64, 3), np.uint8)
    kf = Keyframe(rgb, np.full((64, 64), 1.0, np.float32), X_WC, cam.K)
    assert seen_fraction(pts, [kf], 0.01) == pytest.approx(0.25, abs=0.01)
    blocked = Keyframe(rgb, np.full((64, 64), 0.5, np.float32), X_WC, cam.K)
    assert seen_fraction(pts, [blocked], 0.01) == 0.0
    assert seen_fraction(pts, [blocked, kf], 0.01) == pytest.approx(0.25, abs=0.01)


def test_heldout_split_is_fixed_disjoint_and_covers_every_view(cabin):
    val, test = cabin.heldout_indices("validation"), cabin.heldout_indices("test")
    assert not set(val) & set(test)
    assert sorted(val + test) == list(range(cabin.config.heldout.count))
    assert len(test) == 160
    a = np.array([X[:3, 3] for X in cabin.heldout_views("test")])
    b = np.array([X[:3, 3] for X in cabin.heldout_views("validation")])
    # interleaved halves of a Fibonacci lattice: alike in elevation
    assert abs(a[:, 2].mean() - b[:, 2].mean()) < 0.05
    with pytest.raises(ValueError, match="split"):
        cabin.heldout_views("train")


def test_only_the_evaluation_reads_the_test_views():
    """Every benchmark, sweep and default is tuned on validation views: outside
    gainfield/evaluation.py (and the Scene that defines the split) no code asks for the
    test split, and no code outside the tests asks for 'all' views (which include it)."""
    call = re.compile(r"heldout_(?:views|indices)\(\s*([^)]*)\)")
    offenders = []
    for folder in ("gainfield", "systems", "diagrams", "benchmarks", "notebooks", "models", "tests"):
        for path in (ROOT / folder).rglob("*"):
            if path.suffix not in (".py", ".ipynb") or path.name in (
                    "evaluation.py", "scene.py", "test_evaluation.py"):  # the split's own code and test
                continue
            for arg in call.findall(path.read_text()):
                arg = arg.strip().strip("\\").strip("'\"")
                allowed = {"validation"} | ({"all"} if folder == "tests" else set())
                if arg not in allowed:
                    offenders.append(f"{path.relative_to(ROOT)}: heldout_...({arg})")
    # An Evaluation (test views by default) built outside the final evaluation must ask
    # for the validation split.
    final = {"evaluation.py", "mission.py", "evaluate.py"}
    for folder in ("gainfield", "systems", "diagrams", "benchmarks", "notebooks", "models"):
        for path in (ROOT / folder).rglob("*"):
            if path.suffix not in (".py", ".ipynb") or path.name in final:
                continue
            text = path.read_text()
            for m in re.finditer(r"\bEvaluation\(", text):
                depth, end = 1, m.end()
                while depth and end < len(text):  # the call's arguments, nested calls included
                    depth += {"(": 1, ")": -1}.get(text[end], 0)
                    end += 1
                if 'split="validation"' not in text[m.end():end]:
                    offenders.append(f"{path.relative_to(ROOT)}: Evaluation(...) without split=\"validation\"")
    assert not offenders, offenders


def test_fine_tsdf_of_rendered_views_matches_the_cabin(cabin):
    """Four ground-truth RGB-D views fused at 2 cm: the fused surface lies within a voxel
    of the truth where it exists, and its ray-cast render at a fused view matches that
    view's depth and colour."""
    from gainfield.camera import look_at, view_pose
    from gainfield.fine_tsdf import MeshRenderer, fuse_keyframes
    from gainfield.rendering import GroundTruthRenderer

    cam = cabin.camera_model().scaled(0.3)
    r = GroundTruthRenderer(cabin, cam)
    c = np.array(cabin.config.scene_center)
    kfs = []
    for k in range(4):
        a = k * math.pi / 2
        p = c + np.array([4.0 * math.cos(a), 4.0 * math.sin(a), 1.0])
        X = view_pose(p, *look_at(p, c))
        rgb, depth = r.render(X)
        kfs.append(Keyframe(rgb, depth, X, cam.K, float(k), k))
    tsdf = fuse_keyframes(cabin, kfs, voxel=0.02)
    mesh = tsdf.mesh()
    assert len(mesh.faces) > 1000 and tsdf.memory_bytes() > 0
    pts = mesh.sample(20_000, return_index=False)
    lo, hi = cabin.evaluation_bounds()
    inside = np.all((pts >= lo) & (pts <= hi), axis=1)
    d = cabin.distance_to_surface(pts[inside][::10])
    assert np.median(d) < 0.02 and np.mean(d) < 0.03  # one voxel (pixels here are ~4 cm wide)
    rgb, depth = MeshRenderer(mesh, cam, cabin.config.background_rgb).render(kfs[0].X_WC)
    both = np.isfinite(depth) & np.isfinite(kfs[0].depth) & (kfs[0].depth > 0)
    assert both.mean() > 0.3
    assert np.median(np.abs(depth[both] - kfs[0].depth[both])) < 0.02
    err = np.abs(rgb[both].astype(float) - kfs[0].rgb[both].astype(float)).mean()
    assert err < 20.0, err


class _TruthModel:
    """A stand-in model that renders a scene's ground truth (and counts its renders)."""

    version = 7

    def __init__(self, scene):
        self.scene, self.renders = scene, 0

    def render(self, camera, X, depth_guess=None, color=True, depth="expected"):
        from gainfield.rendering import GroundTruthRenderer

        self.renders += 1
        rgb, depth = GroundTruthRenderer(self.scene, camera).render(X)
        return {"rgb": rgb if color else np.zeros_like(rgb), "depth": depth}


def _ring_keyframes(scene, cam, count=3):
    """Blank keyframes (only their poses matter) on a ring 4 m around the scene centre."""
    from gainfield.camera import look_at, view_pose

    c = np.array(scene.config.scene_center)
    kfs = []
    for k in range(count):
        p = c + np.array([4.0 * math.cos(2.1 * k), 4.0 * math.sin(2.1 * k), 1.2])
        kfs.append(Keyframe(np.zeros((cam.height, cam.width, 3), np.uint8),
                            np.ones((cam.height, cam.width), np.float32), view_pose(p, *look_at(p, c)), cam.K))
    return kfs


def test_nerf_mesh_by_fused_rendered_depth_follows_what_the_model_renders(cabin):
    """A stand-in model that renders the ground truth: fusing its renders at the keyframe
    poses (half resolution) gives the true surface within a fine voxel or two; a method
    name that does not exist is refused."""
    from gainfield.evaluation import nerf_mesh

    kfs = _ring_keyframes(cabin, cabin.camera_model().scaled(0.4))
    mesh = nerf_mesh(_TruthModel(cabin), cabin, volume=None, keyframes=kfs)
    assert len(mesh.faces) > 1000
    d = cabin.distance_to_surface(mesh.sample(5000))
    assert np.median(d) < 0.02
    with pytest.raises(ValueError, match="fused_depth"):
        nerf_mesh(_TruthModel(cabin), cabin, None, kfs, method="marching")


def test_the_mesh_of_one_model_is_extracted_and_scored_once_for_two_evaluations(cabin):
    """The mission's last per-step point and its final evaluation score the same model:
    with a memo, the second call reuses the first's mesh and surface figures (no render at
    a keyframe); a new model version, keyframe or mesh setting is extracted again."""
    from gainfield.evaluation import Evaluation, evaluate_nerf

    cam = cabin.camera_model().scaled(0.2)
    kfs = _ring_keyframes(cabin, cam)
    ev = Evaluation.__new__(Evaluation)  # no test views: the surface side only
    ev.scene, ev.camera, ev.pixels = cabin, cam, None
    ev.view_ids, ev.views, ev.truth = [], [], []
    ev.surface = SurfaceEvaluator(cabin, count=20_000, seed=0)
    model, memo = _TruthModel(cabin), {}
    first, mesh1 = evaluate_nerf(ev, model, None, kfs, memo=memo)
    assert model.renders == 3 and not first["mesh_reused"]
    second, mesh2 = evaluate_nerf(ev, model, None, kfs, memo=memo)
    assert model.renders == 3 and second["mesh_reused"] and mesh2 is mesh1
    assert second["surface"] == first["surface"] and second["surface"]["triangles"] > 1000
    plain, _ = evaluate_nerf(ev, model, None, kfs)            # no memo: extracted again
    assert model.renders == 6 and plain["surface"] == first["surface"]
    model.version = 8                                         # the model trained on
    assert not evaluate_nerf(ev, model, None, kfs, memo=memo)[0]["mesh_reused"] and model.renders == 9
    assert not evaluate_nerf(ev, model, None, kfs[:2], memo=memo)[0]["mesh_reused"]
    assert not evaluate_nerf(ev, model, None, kfs[:2], mesh_resolution=0.03, memo=memo)[0]["mesh_reused"]
    # A grey mesh (the per-step curve's) has the same surface; it is not the coloured one.
    grey, grey_mesh = evaluate_nerf(ev, model, None, kfs, memo=memo, mesh_colour=False)
    assert not grey["mesh_reused"] and grey["surface"] == plain["surface"]
    assert np.all(np.asarray(grey_mesh.visual.vertex_colors)[:, :3] == 128)
    assert not evaluate_nerf(ev, model, None, kfs, memo=memo)[0]["mesh_reused"]


def test_a_near_empty_mesh_is_an_evaluation_error_not_a_number():
    """A mesh with 2% of the ground truth's area in the box (a failed extraction, as the
    childroom's density iso-surface once was: 0.02 m^2) gets no Accuracy / Completion /
    C.R. but an error that says why; at 10% it is scored as usual."""
    from gainfield.evaluation import Evaluation, flat

    floor = trimesh.creation.box(extents=(2.0, 2.0, 0.01))
    floor.apply_translation((0.0, 0.0, -0.005))  # top face: the plane z = 0, 4 m^2
    scene = StandInScene(floor, [-1.0, -1.0, -0.1], [1.0, 1.0, 0.1], threshold=0.05)
    ev = Evaluation.__new__(Evaluation)  # the surface side only: no test views to render
    ev.surface = SurfaceEvaluator(scene, count=20_000, seed=0, observable=False)

    def patch(side):
        m = trimesh.creation.box(extents=(side, side, 1e-3))
        m.apply_translation((0.0, 0.0, -5e-4))
        return m

    tiny = ev.mesh(patch(0.3))              # 0.09 m^2 of 4: 2.2%
    assert tiny["error"].startswith("empty or near-empty mesh") and "2.2%" in tiny["error"]
    assert tiny["accuracy_cm"] is None and tiny["completion_ratio"] is None
    images = {"psnr": {"mean": 20.0, "std": 1.0, "sem": 0.1, "count": 4}, "ssim": {"mean": 0.5},
              "depth_l1_cm": {"mean": 3.0}}
    assert flat(images, tiny)["surface_error"] == tiny["error"]
    empty = ev.mesh(trimesh.Trimesh())
    assert "error" in empty and empty["area_in_box_m2"] == 0.0
    small = ev.mesh(patch(0.64))            # 0.41 m^2: 10%, scored
    # C.R. at 5 cm: the patch and a 5 cm band around it, (0.41 + 2.56 x 0.05 + pi 0.05^2) / 4
    assert "error" not in small and small["completion_ratio"] == pytest.approx(0.136, abs=0.015)
    assert small["accuracy_cm"] < 1.0


@pytest.mark.parametrize("name", ["cabin", "childroom", "alexander"])
def test_fusion_voxel_keeps_the_fine_voxel_at_full_size_and_coarsens_for_small_images(name):
    """At 400 x 400 (and the NeRF mesh's half-resolution renders) every shipped scene fuses
    at its fine voxel; a --quick mission's 100 x 100 images fuse at 0.4 x their pixel
    footprint at d_u, so Open3D's voxel blocks between depth points are not left empty."""
    from gainfield.fine_tsdf import default_fine_voxel, fusion_voxel
    from gainfield.scene import load_scene

    scene = load_scene(name)
    cam = scene.camera_model()
    assert fusion_voxel(scene, cam) == fusion_voxel(scene, cam.scaled(0.5)) == default_fine_voxel(scene)
    p = scene.config.planning
    small = cam.scaled(0.25)
    expected = max(default_fine_voxel(scene), 0.4 * 0.5 * (p.d_min + p.d_max) / small.focal)
    assert fusion_voxel(scene, small) == pytest.approx(expected)
    if name == "cabin":
        assert fusion_voxel(scene, small.scaled(0.5)) > 3 * default_fine_voxel(scene)  # its NeRF mesh


def test_upsampled_depth_is_bilinear_on_smooth_surfaces_and_nearest_at_edges_and_holes():
    """upsample_depth: a tilted plane's depth (linear in the pixel) upsampled is the plane's
    depth at the new pixel centres (inside the border); at a depth edge the new pixels take
    the nearest pixel's depth (no point between the surface and what is behind); a hole
    (inf) stays a hole; factor 1 is a copy; a fractional factor is refused."""
    from gainfield.fine_tsdf import upsample_depth

    H, W, f = 6, 8, 2
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    plane = 2.0 + 0.01 * u + 0.005 * v
    up = upsample_depth(plane, f)
    V, U = np.mgrid[0:H * f, 0:W * f].astype(np.float32)
    want = 2.0 + 0.01 * (U - 0.5) / f + 0.005 * (V - 0.5) / f
    inner = (slice(1, -1), slice(1, -1))
    assert up.shape == (H * f, W * f)
    assert np.allclose(up[inner], want[inner], atol=1e-6)
    step = np.where(u < 4, 2.0, 5.0).astype(np.float32)
    step[0, 0] = np.inf
    up = upsample_depth(step, f)
    assert set(np.unique(up[np.isfinite(up)]).tolist()) == {2.0, 5.0}   # nothing in between
    assert np.array_equal(up[:, :8] == 2.0, np.isfinite(up[:, :8])) and np.all(up[:, 8:] == 5.0)
    assert np.isinf(up[:2, :2]).all() and np.isfinite(up[2:, :8]).all()
    assert np.array_equal(upsample_depth(step, 1), step)
    with pytest.raises(ValueError, match="factor must be a positive integer, got 1.5"):
        upsample_depth(step, 1.5)


def _plinth_scene(tmp_path):
    """A 2 m cube standing on a 3 x 3 x 0.2 m plinth on the ground: the plinth's top under
    the cube and the cube's bottom (4 m^2 each) face each other inside the solids, where no
    camera can look; the cube's inside is free space no flight can reach."""
    from gainfield.scene import load_scene

    ground = trimesh.Trimesh([[-8, -8, 0], [8, -8, 0], [8, 8, 0], [-8, 8, 0]], [[0, 1, 2], [0, 2, 3]])
    plinth = trimesh.creation.box(extents=(3.0, 3.0, 0.2))
    plinth.apply_translation((0.0, 0.0, 0.1))
    cube = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    cube.apply_translation((0.0, 0.0, 1.2))
    mesh_path = tmp_path / "plinth.ply"
    trimesh.util.concatenate([ground, plinth, cube]).export(mesh_path)
    ov = tmp_path / "plinth.yaml"
    ov.write_text("evaluation_box: {min: [-2.0, -2.0, 0.05], max: [2.0, 2.0, 2.5]}\n"
                  "completion_threshold: 0.05\n")
    return load_scene(mesh_path, overrides=ov), cube


def test_faces_no_camera_can_reach_are_left_out_of_completion(tmp_path, monkeypatch):
    """Observable: 5 m^2 of plinth top around the cube, 2.4 of plinth sides, 16 + 4 of the
    cube: 27.4 of 35.4 m^2 (0.774).  A reconstruction of the cube without its bottom covers
    its 20 m^2 and, within the 5 cm threshold, a strip of 8 m x 5 cm = 0.4 m^2 of the
    plinth's top around it: C.R. 20.4 / 27.4 = 0.745 over the observable surface; over the
    whole the same strips inside the solids count too (0.8 m^2): 21.2 / 35.4 = 0.599.
    Rays from the hidden faces up into the cube meet free space there, so only the rule
    that the space must connect to the start keeps them out."""
    monkeypatch.setenv("GAINFIELD_CACHE", str(tmp_path / "cache"))
    from gainfield.metrics import SurfaceEvaluator, observable_mask

    scene, cube = _plinth_scene(tmp_path)
    ev = SurfaceEvaluator(scene, count=60_000, seed=0)
    assert ev.observable.mean() == pytest.approx(27.4 / 35.4, abs=0.015)
    pts = ev.gt.points[ev.gt.inside]
    under = (np.abs(pts[:, 2] - 0.2) < 1e-6) & (np.abs(pts[:, :2]).max(axis=1) < 0.999)
    ring = (np.abs(pts[:, 2] - 0.2) < 1e-6) & (np.abs(pts[:, :2]).max(axis=1) > 1.05)
    assert under.sum() > 1000 and not ev.observable[under].any()
    assert ev.observable[ring].mean() > 0.99
    open_cube = trimesh.Trimesh(cube.vertices, cube.faces[cube.triangles_center[:, 2] > 0.21])
    m = ev.score(open_cube)
    assert m.completion_ratio == pytest.approx(20.4 / 27.4, abs=0.02)
    assert m.completion_ratio_whole == pytest.approx(21.2 / 35.4, abs=0.02)
    assert m.as_dict()["whole_surface"]["completion_ratio"] == m.completion_ratio_whole
    # the ceiling is read over the same observable points; the whole-surface evaluator
    # keeps every point
    assert ev.ceiling().completion_ratio > 0.99
    whole = SurfaceEvaluator(scene, count=60_000, seed=0, observable=False)
    assert whole.observable.all()
    assert whole.score(open_cube).completion_ratio == pytest.approx(m.completion_ratio_whole, abs=1e-9)
    # cached on disk: the same answer again, read back
    assert (tmp_path / "cache" / "observable").is_dir()
    assert np.array_equal(observable_mask(scene, pts), ev.observable)
