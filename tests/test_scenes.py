"""Scenes: shipped scenes, every input format, bad inputs, ground truth, held-out views."""

import math

import numpy as np
import pytest
import trimesh

from gainfield.camera import CameraModel, look_at, view_pose
from gainfield.rendering import GroundTruthRenderer
from gainfield.scene import SceneError, load_scene


@pytest.mark.parametrize("name,size,views", [("cabin", (5, 5, 3), 28), ("childroom", (6, 6, 3), 40),
                                              ("alexander", (50, 40, 30), 28)])
def test_shipped_scene_scales_and_parameters(name, size, views):
    scene = load_scene(name)
    lo, hi = scene.ground_truth_mesh(crop=True).bounds
    extent = hi - lo
    # "About" the paper's size: within a factor 0.55..1.25 on every axis.
    assert np.all(extent > 0.55 * np.array(size)) and np.all(extent < 1.25 * np.array(size)), extent
    assert scene.config.view_budget == views
    cam = scene.camera_model()
    assert (cam.width, cam.height) == (400, 400)
    assert cam.focal == pytest.approx(300.0, abs=0.1)  # 67.38 deg over 400 px
    assert scene.config.lights, "lights must be fixed in the world frame, from the YAML"


def test_table_iii_parameters():
    expected = {"cabin": (3, 0.1, 0.2, 6, 3, 5, 2.5, 4.5), "childroom": (1, 0.1, 0.2, 6, 5, 12, 1.5, 3.5),
                "alexander": (30, 1, 2, 80, 3, 5, 30, 50)}
    for name, values in expected.items():
        p = load_scene(name).config.planning
        assert (p.l_s, p.l_res, p.l_step, p.d_f, p.n_pitch, p.n_yaw, p.d_min, p.d_max) == values


def _ray_depth(mesh, X_WC, camera, pixels):
    """Depth (z in C) of the first hit of each pixel's ray, by trimesh ray casting."""
    rays_C = camera.pixel_rays(pixels[:, 0], pixels[:, 1])
    dirs = rays_C @ X_WC[:3, :3].T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.tile(X_WC[:3, 3], (len(pixels), 1))
    locs, idx, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
    depth = np.full(len(pixels), np.inf)
    z = (locs - X_WC[:3, 3]) @ X_WC[:3, 2]
    np.minimum.at(depth, idx, z)  # the nearest hit of each ray
    return depth


@pytest.mark.parametrize("fmt", ["obj", "obj_no_normals", "gltf", "glb", "ply", "stl", "sdf", "urdf"])
def test_every_format_renders_where_ground_truth_is(fmt, mesh_files):
    scene = load_scene(mesh_files[fmt])
    gt = scene.ground_truth_mesh()
    assert np.allclose(gt.bounds, [[0, 0, 0], [1, 2, 0.8]], atol=1e-5), gt.bounds
    camera = CameraModel(64, 48, math.radians(60))
    renderer = GroundTruthRenderer(scene, camera)
    p_WC = np.array([1.9, -0.7, 1.5])
    X_WC = view_pose(p_WC, *look_at(p_WC, [0.5, 1.0, 0.4]))
    _, depth = renderer.render(X_WC)
    rng = np.random.default_rng(0)
    pixels = np.stack([rng.integers(0, 64, 600), rng.integers(0, 48, 600)], axis=1)
    expected = _ray_depth(gt, X_WC, camera, pixels.astype(float))
    got = depth[pixels[:, 1], pixels[:, 0]].astype(float)
    hit = np.isfinite(expected)
    assert hit.sum() > 100, "the view must see the object"
    # Pixels at silhouettes may differ; 95% agree to 1 mm.
    agree = np.abs(got[hit] - expected[hit]) < 1e-3
    assert agree.mean() > 0.95, (fmt, agree.mean())
    miss_agrees = ~np.isfinite(got[~hit]) | (got[~hit] == 0)
    assert miss_agrees.mean() > 0.95, (fmt, miss_agrees.mean())


def test_bad_inputs_name_file_and_problem(tmp_path, mesh_files):
    with pytest.raises(SceneError, match="nowhere.obj: no such file"):
        load_scene(tmp_path / "nowhere.obj")
    odd = tmp_path / "thing.xyz"
    odd.write_text("1 2 3\n")
    with pytest.raises(SceneError, match=r"thing.xyz: unknown scene format '.xyz'"):
        load_scene(odd)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(SceneError, match="empty.obj.*empty geometry"):
        load_scene(empty)
    inside = tmp_path / "inside.yaml"
    inside.write_text("start: {position: [0.5, 1.0, 0.25], yaw_deg: 0.0}\n")
    with pytest.raises(SceneError, match=r"thing.obj \(with overrides .*inside.yaml\): start position .* is inside the geometry"):
        load_scene(mesh_files["obj"], overrides=inside)
    typo = tmp_path / "typo.yaml"
    typo.write_text("view_budgett: 3\n")
    with pytest.raises(SceneError, match="typo.yaml.*view_budgett"):
        load_scene(mesh_files["obj"], overrides=typo)
    wrong_type = tmp_path / "wrong.yaml"
    wrong_type.write_text("view_budget: lots\n")
    with pytest.raises(SceneError, match="wrong.yaml.*view_budget"):
        load_scene(mesh_files["obj"], overrides=wrong_type)
    missing_geometry = tmp_path / "scene.yaml"
    missing_geometry.write_text("geometry: gone.obj\n")
    with pytest.raises(SceneError, match="scene.yaml: geometry file 'gone.obj' not found"):
        load_scene(missing_geometry)


def test_overrides_replace_fields(tmp_path, mesh_files):
    o = tmp_path / "o.yaml"
    o.write_text("view_budget: 7\nplanning: {l_s: 1.5}\n")
    scene = load_scene(mesh_files["ply"], overrides=o)
    assert scene.config.view_budget == 7 and scene.config.planning.l_s == 1.5


def test_ground_truth_samples_lie_on_the_mesh(cabin):
    pts = cabin.sample_surface(20_000, seed=3)
    assert pts.shape == (20_000, 3)
    assert np.max(cabin.distance_to_surface(pts[:2000])) < 1e-6
    lo, hi = cabin.evaluation_bounds()
    assert np.all(pts >= lo - 1e-9) and np.all(pts <= hi + 1e-9)
    again = cabin.sample_surface(20_000, seed=3)
    assert np.array_equal(pts, again), "samples must be seeded"


def test_cropped_mesh_stays_in_box(cabin):
    lo, hi = cabin.evaluation_bounds()
    cropped = cabin.ground_truth_mesh(crop=True)
    assert np.all(cropped.bounds[0] >= lo - 1e-6) and np.all(cropped.bounds[1] <= hi + 1e-6)
    assert cropped.area < cabin.ground_truth_mesh().area


def test_heldout_views_of_childroom_are_in_free_space():
    scene = load_scene("childroom")
    # Its walls, floor and ceiling lie on its evaluation box: the cropped room is all of it.
    assert scene.ground_truth_mesh(crop=True).area == pytest.approx(scene.ground_truth_mesh().area)
    views = scene.heldout_views("all")
    assert len(views) == 320
    p = np.array([X[:3, 3] for X in views])
    assert np.min(scene.distance_to_surface(p)) >= 1.0
    lo, hi = scene.flight_bounds()
    assert np.all(p >= lo) and np.all(p <= hi)
    assert np.array_equal(p, np.array([X[:3, 3] for X in scene.heldout_views("all")]))


def test_heldout_views_of_cabin_on_hemisphere_look_at_centre(cabin):
    views = cabin.heldout_views("all")
    c = np.array(cabin.config.scene_center)
    assert len(views) == 320
    for X in views:
        assert np.linalg.norm(X[:3, 3] - c) == pytest.approx(3.0)
        assert X[2, 3] >= c[2]
        to_c = (c - X[:3, 3]) / 3.0
        assert X[:3, 2] @ to_c == pytest.approx(1.0)
    p = np.array([X[:3, 3] for X in views])
    assert np.min(cabin.distance_to_surface(p)) > 0.5, "held-out views must be clear of the cabin"


def test_ground_truth_renderer_images_are_copies(cabin):
    r = GroundTruthRenderer(cabin, cabin.camera_model().scaled(0.2))
    views = cabin.heldout_views("validation")
    a, da = r.render(views[0])
    a0, da0 = a.copy(), da.copy()
    r.render(views[50])
    assert np.array_equal(a, a0) and np.array_equal(da, da0)
    rgb, depth = r.render_many(views[:3])
    assert rgb.shape == (3, 80, 80, 3) and depth.shape == (3, 80, 80)
    assert rgb.std() > 10, "textured scene"
