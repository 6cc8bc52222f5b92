"""Coarse TSDF: fusion accuracy, occupancy states, inflation, segment checks, ray casts."""

import math

import numpy as np
import pytest
import trimesh

from gainfield.camera import CameraModel, look_at, view_pose
from gainfield.rendering import GroundTruthRenderer
from gainfield.scene import load_scene
from gainfield.tsdf import EMPTY, OCCUPIED, UNOBSERVED, TsdfVolume, ViewCostConfig

CAMERA = CameraModel(120, 90, math.radians(67.38))


def _scene(tmp_path, mesh, name):
    path = tmp_path / f"{name}.ply"
    mesh.export(str(path))
    o = tmp_path / f"{name}.yaml"
    o.write_text("start: {position: [0.0, -3.0, 1.0], yaw_deg: 90.0}\n"
                 "flight_volume: {min: [-6, -6, -6], max: [6, 6, 6]}\n"
                 "camera: {depth_max: 20.0}\nvehicle_clearance: 0.1\n")
    return load_scene(path, overrides=o)


def _fuse(scene, volume, poses):
    r = GroundTruthRenderer(scene, CAMERA)
    for X in poses:
        _, depth = r.render(X)
        volume.integrate(depth, CAMERA, X)


def test_fused_sphere_is_within_half_a_voxel_of_the_true_distance(tmp_path):
    c, radius = np.array([0.2, 0.1, 0.0]), 0.8
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    sphere.apply_translation(c)
    scene = _scene(tmp_path, sphere, "sphere")
    vol = TsdfVolume([-2, -2, -2], [2, 2, 2], 0.05, truncation=0.2, d_near=0.1, d_far=6.0)
    poses = []
    for k in range(8):
        a = 2 * math.pi * k / 8
        for elev in (-0.5, 0.5):
            p = c + 2.5 * np.array([math.cos(a) * math.cos(elev), math.sin(a) * math.cos(elev),
                                    math.sin(elev)])
            poses.append(view_pose(p, *look_at(p, c)))
    _fuse(scene, vol, poses)
    # Voxels with surface evidence worth at least half a frontal observation (what the
    # mesh uses too).
    idx = np.argwhere(vol.weight >= 0.5)
    centres = vol.centers(idx)
    true_sdf = np.linalg.norm(centres - c, axis=1) - radius
    near = np.abs(true_sdf) < vol.voxel_size
    assert near.sum() > 2000
    fused = vol.tsdf[tuple(idx[near].T)].astype(float) * vol.truncation
    err = np.abs(fused - true_sdf[near])
    half = 0.5 * vol.voxel_size
    # Voxels near the surface: typical error a tenth of a voxel, 95% within half a voxel
    # (the rest are rim voxels seen mostly at grazing angles).
    assert np.median(err) < 0.2 * vol.voxel_size, np.median(err)
    assert np.percentile(err, 95) < half, np.percentile(err, 95)
    # The surface (the zero crossing) lies on the sphere within half a voxel.
    m = vol.mesh()
    assert len(m.faces) > 2000
    surf_err = np.abs(np.linalg.norm(m.vertices - c, axis=1) - radius)
    assert np.percentile(surf_err, 99) < half and surf_err.max() < 0.6 * vol.voxel_size


@pytest.mark.parametrize("yaw,pitch,p", [(math.pi / 2, 0.0, [0.0, -3.0, 1.5]),
                                         (math.pi / 2 + 0.4, 0.2, [1.0, -2.5, 1.0])])
def test_fused_plane_is_within_half_a_voxel_of_the_true_distance(tmp_path, yaw, pitch, p):
    scene = _wall_scene(tmp_path)
    vol = TsdfVolume([-3, -5, 0], [3, 3, 3], 0.1, truncation=0.3, d_near=0.2, d_far=6.0)
    _fuse(scene, vol, [view_pose(p, yaw, pitch)])
    idx = np.argwhere(vol.weight > 0)
    true_sdf = -vol.centers(idx)[:, 1]  # the wall's front face is the plane y = 0
    near = np.abs(true_sdf) < vol.voxel_size
    assert near.sum() > 1000
    fused = vol.tsdf[tuple(idx[near].T)].astype(float) * vol.truncation
    assert np.max(np.abs(fused - true_sdf[near])) < 0.5 * vol.voxel_size


def _wall_scene(tmp_path, doorway=False):
    """A wall in the plane y = 0 (0.2 m thick, 6 x 3 m), optionally with a 1 m doorway."""
    parts = []
    if doorway:
        for x0, x1 in ((-3.0, -0.5), (0.5, 3.0)):
            b = trimesh.creation.box(extents=(x1 - x0, 0.2, 3.0))
            b.apply_translation((0.5 * (x0 + x1), 0.1, 1.5))
            parts.append(b)
        lintel = trimesh.creation.box(extents=(1.0, 0.2, 1.0))
        lintel.apply_translation((0.0, 0.1, 2.5))
        parts.append(lintel)
    else:
        b = trimesh.creation.box(extents=(6.0, 0.2, 3.0))
        b.apply_translation((0.0, 0.1, 1.5))
        parts.append(b)
    return _scene(tmp_path, trimesh.util.concatenate(parts), "door" if doorway else "wall")


def test_states_in_front_at_and_behind_a_wall(tmp_path):
    scene = _wall_scene(tmp_path)
    vol = TsdfVolume([-3, -4, 0], [3, 3, 3], 0.1, truncation=0.3, d_near=0.2, d_far=6.0)
    _fuse(scene, vol, [view_pose([0, -3, 1.2], math.pi / 2, 0.0)])
    assert vol.state_at([0.0, -1.0, 1.2])[0] == EMPTY       # in front
    assert vol.state_at([0.0, 0.02, 1.2])[0] == OCCUPIED     # at the surface
    assert vol.state_at([0.0, 1.5, 1.2])[0] == UNOBSERVED    # behind, past the truncation
    assert vol.state_at([0.0, 10.0, 1.2])[0] == UNOBSERVED   # outside the volume


def test_rays_without_return_clear_space_up_to_the_far_range(tmp_path):
    scene = _wall_scene(tmp_path)
    vol = TsdfVolume([-3, -8, 0], [3, 3, 3], 0.1, truncation=0.3, d_near=0.2, d_far=3.0)
    # Looking away from the wall: nothing returns.
    _fuse(scene, vol, [view_pose([0, -2, 1.2], -math.pi / 2, 0.0)])
    assert vol.state_at([0.0, -4.5, 1.2])[0] == EMPTY          # 2.5 m along the ray
    assert vol.state_at([0.0, -5.5, 1.2])[0] == UNOBSERVED     # beyond d_far = 3 m


def test_inflation_is_a_ball_of_the_radius():
    vol = TsdfVolume([-1, -1, -1], [1, 1, 1], 0.05)
    vol.count[:] = 1  # all observed, free
    c = np.array([20, 20, 20])
    vol.tsdf[tuple(c)] = -1.0
    vol.weight[tuple(c)] = 1.0  # one occupied voxel
    vol.version += 1
    r = 0.3
    blocked = vol.inflated(r)
    centre = vol.centers(c)
    idx = np.argwhere(blocked)
    dist = np.linalg.norm(vol.centers(idx) - centre, axis=1)
    assert dist.max() <= r + 1e-9
    # A ball, not an axis cross: a diagonal voxel at 0.9 r is blocked.
    diag = centre + 0.9 * r * np.ones(3) / math.sqrt(3)
    assert vol.inflated(r)[tuple(vol.index_of(diag[None])[0][0])]
    # Everything within the radius along the axes, and nothing beyond it.
    assert blocked[tuple(c + [6, 0, 0])] and not blocked[tuple(c + [7, 0, 0])]
    expected = (4 / 3) * math.pi * (r / 0.05) ** 3
    assert abs(blocked.sum() - expected) / expected < 0.1


def test_unobserved_space_is_inflated_by_at_most_its_own_radius():
    """Free space keeps min(r, unobserved_inflation) from unobserved voxels and r from
    occupied ones; radius 0 and ``unobserved_blocked=False`` leave unobserved space alone."""
    vol = TsdfVolume([-1, -1, -1], [1, 1, 1], 0.1, unobserved_inflation=0.2)
    vol.count[:] = 1
    vol.count[:, :, :5] = 0                      # z < -0.5: never observed
    vol.version += 1
    x = lambda z: np.array([[0.05, 0.05, z]])    # noqa: E731  voxel centres above it
    # The nearest unobserved centre is at z = -0.55.
    assert not vol.free_at(x(-0.35), 0.4)[0]     # 0.2 m: blocked (<= 0.2)
    assert vol.free_at(x(-0.25), 0.4)[0]         # 0.3 m: free (only 0.2 m kept, not 0.4)
    assert not vol.free_at(x(-0.45), 0.1)[0] and vol.free_at(x(-0.35), 0.1)[0]  # min(r, 0.2)
    assert vol.free_at(x(-0.45), 0.0)[0]         # radius 0: every EMPTY voxel
    assert vol.free_at(x(-0.45), 0.4, unobserved_blocked=False)[0]
    margin = vol.clearance_margin(0.4)
    i = vol.index_of(x(-0.25))[0][0]
    assert margin[tuple(i)] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="unobserved_inflation"):
        TsdfVolume([-1, -1, -1], [1, 1, 1], 0.1, unobserved_inflation=-0.1)
    # Off by default (0): as before, only occupied space is inflated.
    vol0 = TsdfVolume([-1, -1, -1], [1, 1, 1], 0.1)
    vol0.count[:] = 1
    vol0.count[:, :, :5] = 0
    vol0.version += 1
    assert vol0.free_at(x(-0.45), 0.4)[0]


def test_segment_through_wall_is_blocked_and_through_doorway_is_not(tmp_path):
    scene = _wall_scene(tmp_path, doorway=True)
    vol = TsdfVolume([-3, -4, 0], [3, 4, 3], 0.1, truncation=0.3, d_near=0.2, d_far=8.0)
    poses = [view_pose([x, -3.0, 1.0], math.pi / 2, 0.0) for x in (-0.6, 0.0, 0.6)]
    _fuse(scene, vol, poses)
    p_front = np.array([[0.0, -2.0, 1.0], [-2.0, -2.0, 1.0]])
    p_back = np.array([[0.0, 2.0, 1.0], [-2.0, 2.0, 1.0]])
    free = vol.segments_free(p_front, p_back, radius=0.15)
    assert free[0], "through the doorway"
    assert not free[1], "through the wall"
    # Edges, not only nodes: both ends free, the middle in the wall.
    ends = vol.free_at(np.array([[-2.0, -2.0, 1.0], [-2.0, 3.5, 1.0]]), radius=0.15,
                       unobserved_blocked=False)
    assert ends.all()
    assert not vol.segments_free([[-2.0, -2.0, 1.0]], [[-2.0, 3.5, 1.0]], radius=0.15,
                                 unobserved_blocked=False)[0]


def test_ray_cast_depth_view_depth_and_view_cost(tmp_path):
    """Ray casts refine hits to the TSDF's zero crossing: a wall 3 m away reads 3.000 m
    (median; 2.947 with the refinement off, the first occupied voxel's centre), within 1 cm.
    The view cost is the reference code's (ViewCostConfig "reference"): a ray hitting a
    surface observed N times at depth d scores 1 / (1 + 0.1 d N), a ray into unobserved
    space with no surface 0.2 x its unobserved fraction.  So the filter prefers a view of a
    surface seen once (here 0.59) to a view into unknown emptiness (0.2 exactly), and a
    surface seen twice less than once.  The paper's commented-out formula (lambda_u = 2,
    squared fraction, d^2) orders the two the other way: the unknown view scores 1."""
    scene = _wall_scene(tmp_path)
    vol = TsdfVolume([-3, -5, 0], [3, 3, 3], 0.1, truncation=0.3, d_near=0.2, d_far=6.0)
    X = view_pose([0, -3, 1.5], math.pi / 2, 0.0)
    _fuse(scene, vol, [X])
    rays = vol.view_rays(CAMERA, 500, seed=1)
    rc = vol.cast_rays(X, rays)
    assert rc.hit.mean() > 0.5
    assert np.median(rc.depth[rc.hit]) == pytest.approx(3.0, abs=0.01)
    assert vol.view_depth(X, rays) == pytest.approx(3.0, abs=0.03)  # rim rays pull the mean in
    seen, d_v = vol.view_cost(X, rays)
    hit = rc.hit.mean()
    # hits: 1 / (1 + 0.1 x 3 m x 1 observation); misses (past the wall's edge) at most 0.2
    assert hit / 1.3 - 0.01 <= seen <= hit / 1.3 + (1 - hit) * 0.2 + 0.01
    X_back = view_pose([0, -4.5, 1.5], -math.pi / 2, 0.0)  # into the unobserved space behind
    unseen, d_back = vol.view_cost(X_back, rays)
    assert unseen == pytest.approx(0.2) and math.isnan(d_back)
    assert seen > unseen
    paper = ViewCostConfig(kind="paper", lambda_u=2.0)
    assert vol.view_cost(X_back, rays, paper)[0] == pytest.approx(1.0)
    assert vol.view_cost(X_back, rays, paper)[0] > vol.view_cost(X, rays, paper)[0]
    fresh = TsdfVolume([-3, -5, 0], [3, 3, 3], 0.1)
    all_unknown, _ = fresh.view_cost(X, rays, paper)
    assert all_unknown == pytest.approx(1.0)
    # A second observation of the same surface lowers the view's score (N_obs grows).
    _fuse(scene, vol, [X])
    again, _ = vol.view_cost(X, rays)
    assert again < seen
    assert again == pytest.approx(seen - hit * (1 / 1.3 - 1 / 1.6), abs=0.01)


def test_a_view_through_a_removed_post_carves_it_free(tmp_path):
    """A post seen once, then views of the same place without it: each ray that passes
    the post's voxel and returns from the wall 1.5 m behind carves it, averaging +1 with
    confidence 0.3 into the frontal observation's weight 1, so after n views its TSDF is
    0.3 n / (1 + 0.3 n) of the truncation: free after the first.  With carving off it
    stays occupied; the wall, where the rays return, is never carved."""
    wall = trimesh.creation.box(extents=(6.0, 0.2, 3.0))
    wall.apply_translation((0.0, 0.1, 1.5))
    post = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
    post.apply_translation((0.0, -1.5, 1.5))
    with_post = _scene(tmp_path, trimesh.util.concatenate([wall, post]), "post")
    without = _scene(tmp_path, wall, "nopost")
    p_post, p_wall = np.array([[0.0, -1.62, 1.5]]), np.array([[0.6, 0.02, 1.5]])
    for carve in (0.3, 0.0):
        vol = TsdfVolume([-3, -5, 0], [3, 3, 3], 0.1, truncation=0.3, d_near=0.2, d_far=6.0,
                         carve_confidence=carve)
        _fuse(with_post, vol, [view_pose([0, -3, 1.5], math.pi / 2, 0.0)])
        assert vol.state_at(p_post)[0] == OCCUPIED
        i = tuple(vol.index_of(p_post)[0][0])
        for n in range(1, 4):
            _fuse(without, vol, [view_pose([0.05 * n, -3, 1.5], math.pi / 2, 0.0)])
            expected = carve * n / (1 + carve * n)
            assert float(vol.tsdf[i]) == pytest.approx(expected, abs=0.01), (carve, n)
        assert vol.state_at(p_post)[0] == (EMPTY if carve else OCCUPIED)
        assert vol.state_at(p_wall)[0] == OCCUPIED


def test_mark_free_observes_a_ball_around_the_camera_but_never_a_surface():
    vol = TsdfVolume([-1, -1, -1], [1, 1, 1], 0.1)
    c = np.array([0.05, 0.05, 0.05])                # a voxel centre
    surface = tuple(vol.index_of((c + [0.2, 0.0, 0.0])[None])[0][0])
    vol.tsdf[surface], vol.weight[surface] = -0.5, 1.0
    vol.mark_free(c, 0.3)
    idx = np.argwhere(np.ones(tuple(vol.dims), bool))
    d = np.linalg.norm(vol.centers(idx) - c, axis=1)
    count = vol.count[tuple(idx.T)]
    is_surface = np.all(idx == surface, axis=1)
    assert np.all(count[(d < 0.3 - 1e-6) & ~is_surface] == 1)   # (the sphere's rim is
    assert np.all(count[d > 0.3 + 1e-6] == 0)                   # float noise either way)
    assert ((d < 0.3 - 1e-6) & ~is_surface).sum() == 92   # lattice points in a 3-voxel ball, less one
    assert vol.count[surface] == 0                  # surface evidence is left as it was
    vol.version += 1
    assert vol.state_at(c[None])[0] == EMPTY and vol.state_at((c + [0.2, 0, 0])[None])[0] == OCCUPIED
    assert vol.state_at((c + [0.0, 0.4, 0.0])[None])[0] == UNOBSERVED


def test_fine_volume_memory_is_ten_bytes_a_voxel():
    """float32 TSDF and weight (the compiled fusion works in float32), uint16 count; the
    scene loader's memory check counts on no more (COARSE_BYTES_PER_VOXEL)."""
    from gainfield.scene import COARSE_BYTES_PER_VOXEL

    vol = TsdfVolume([0, 0, 0], [1, 1, 1], 0.02)
    assert tuple(vol.dims) == (50, 50, 50)
    assert vol.nbytes() == 10 * 50**3 <= COARSE_BYTES_PER_VOXEL * 50**3


def test_bad_volume_arguments():
    with pytest.raises(ValueError, match="voxel_size must be positive"):
        TsdfVolume([0, 0, 0], [1, 1, 1], 0.0)
    with pytest.raises(ValueError, match="hi > lo"):
        TsdfVolume([0, 0, 0], [1, -1, 1], 0.1)
    vol = TsdfVolume([0, 0, 0], [1, 1, 1], 0.1)
    with pytest.raises(ValueError, match="does not match the camera"):
        vol.integrate(np.ones((5, 5), np.float32), CAMERA, np.eye(4))


def test_the_compiled_fusion_matches_the_numpy_reference():
    """The numba kernel against the numpy fusion it replaced (tests/tsdf_reference.py),
    frame by frame on rendered cabin depth with invalid and too-near pixels: the same
    voxels seen, the same surface band and values to float32 rounding (but for a few
    voxels on the band's edge)."""
    import math

    from gainfield.camera import look_at, view_pose
    from gainfield.rendering import GroundTruthRenderer
    from gainfield.scene import load_scene
    from gainfield.tsdf import TsdfVolume
    from tsdf_reference import integrate_reference

    scene = load_scene("cabin")
    cam = scene.camera_model().scaled(0.5)
    r = GroundTruthRenderer(scene, cam)
    c = np.array(scene.config.scene_center)
    lo, hi = scene.flight_bounds()
    p = scene.config.planning
    ours, ref = (TsdfVolume(lo - [0, 0, 0.5], hi, 0.1, p.truncation, p.d_n, p.d_f,
                            camera_free_radius=0.5) for _ in range(2))
    rng = np.random.default_rng(0)
    for k in range(6):
        a = 2 * math.pi * k / 6
        pos = c + np.array([3.6 * math.cos(a), 3.6 * math.sin(a), 0.3 + 0.8 * (k % 2)])
        X = view_pose(pos, *look_at(pos, c))
        depth = r.render(X)[1].copy()
        depth[rng.random(depth.shape) < 0.02] = np.nan   # invalid returns
        depth[:3, :] = 0.2                               # nearer than d_near
        ours.integrate(depth, cam, X)
        integrate_reference(ref, depth, cam, X)
        assert np.array_equal(ours.count, ref.count), k   # the same voxels seen
        both = (ours.weight > 0) & (ref.weight > 0)
        either = (ours.weight > 0) | (ref.weight > 0)
        # The band's edge (|sdf| = truncation) is decided in float32 here and partly in
        # float64 there: a few voxels in 10k fall on either side of it (measured 4-7).
        assert either.sum() - both.sum() <= 1e-3 * either.sum(), k
        close = (np.abs(ours.tsdf - ref.tsdf) < 1e-5) & (np.abs(ours.weight - ref.weight) < 1e-5)
        assert close[both].mean() > 0.999, k
    assert (ours.weight > 0).sum() > 500 and ours.version == ref.version == 6


def test_the_compiled_ray_march_matches_the_numpy_reference():
    """The batched ray cast (gainfield.tsdf_kernel.march_rays) against the numpy cast it
    replaced (tests/tsdf_reference.py) on a partly fused cabin map, from views inside,
    outside and at the edge of the volume: every depth, count and hit count equal."""
    import math

    from gainfield.camera import look_at, view_pose
    from gainfield.rendering import GroundTruthRenderer
    from gainfield.scene import load_scene
    from gainfield.tsdf import TsdfVolume
    from tsdf_reference import cast_rays_reference

    scene = load_scene("cabin")
    cam = scene.camera_model().scaled(0.25)
    r = GroundTruthRenderer(scene, cam)
    c = np.array(scene.config.scene_center)
    lo, hi = scene.flight_bounds()
    p = scene.config.planning
    vol = TsdfVolume(lo, hi, 0.1, p.truncation, p.d_n, p.d_f)
    for k in range(3):
        pos = c + np.array([3.6 * math.cos(k), 3.6 * math.sin(k), 0.5])
        X = view_pose(pos, *look_at(pos, c))
        vol.integrate(r.render(X)[1].copy(), cam, X)
    rays = TsdfVolume.view_rays(cam, 300, seed=1)
    poses = []
    for pos in (c + [3.6, 0.0, 0.5], c + [-4.0, 2.0, 2.5], np.asarray(hi) + 0.5, np.asarray(lo) - [1, 0, 0]):
        poses.append(view_pose(pos, *look_at(pos, c)))
    batch = vol.cast_rays_batch(np.array(poses), rays)
    hits = 0
    for i, X in enumerate(poses):
        depth, unobserved, passed, hit_count = cast_rays_reference(vol, X, rays)
        # (the directions are rotated by einsum here, by matmul there: 1e-15 m apart)
        assert np.allclose(batch.depth[i], depth, rtol=0, atol=1e-9, equal_nan=True), i
        assert np.array_equal(np.isfinite(batch.depth[i]), np.isfinite(depth)), i
        assert np.array_equal(batch.unobserved[i], unobserved), i
        assert np.array_equal(batch.passed[i], passed), i
        assert np.array_equal(batch.hit_count[i], hit_count), i
        hits += int(np.isfinite(depth).sum())
    assert hits > 100 and (batch.unobserved > 0).any()


def test_a_frame_marks_free_only_the_vehicles_body_not_the_unseen_space_around_it():
    """The childroom mission once flew into a bed: each frame marked a 0.8 m ball around
    the camera free (inflation + 2 lattice steps), and so the bed's top, 0.5 m under a
    camera looking ahead, which no frame saw; the planner set a goal 5 cm above it. Now
    the ball is the vehicle's body (half its clearance), at least its own voxel."""
    from gainfield.camera import look_at, view_pose
    from gainfield.rendering import GroundTruthRenderer
    from gainfield.scene import load_scene
    from gainfield.tsdf import camera_free_radius, make_volume_factory, unobserved_inflation

    scene = load_scene("childroom")
    assert camera_free_radius(scene) == pytest.approx(0.125)
    assert unobserved_inflation(scene) == pytest.approx(0.225)   # body 0.125 + a 0.1 m voxel
    vol = make_volume_factory(scene)()
    assert vol.unobserved_inflation == pytest.approx(0.225)
    cam = scene.camera_model().scaled(0.25)
    p = np.array([-2.45, 1.05, 1.05])                   # 0.55 m above the bed's top (z 0.5)
    X = view_pose(p, *look_at(p, p + [1.0, 0.0, 0.0]))  # looking ahead, level
    _, depth = GroundTruthRenderer(scene, cam).render(X)
    vol.integrate(depth, cam, X)
    assert scene.distance_to_surface((p - [0.0, 0.0, 0.5])[None])[0] < 0.06
    assert vol.state_at(p[None])[0] == EMPTY                                # the vehicle's voxel
    assert vol.state_at((p - [0.0, 0.0, 0.5])[None])[0] == UNOBSERVED      # 5 cm above the bed
    assert vol.state_at((p - [0.0, 0.0, 0.3])[None])[0] == UNOBSERVED
    assert vol.state_at((p + [1.0, 0.0, 0.0])[None])[0] == EMPTY           # seen ahead
