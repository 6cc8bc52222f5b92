"""Vehicle and camera: hover, gimbal camera projection, depth exactness and noise."""

import math

import numpy as np
import pytest
import trimesh
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform
from pydrake.systems.sensors import RgbdSensor

from gainfield.camera import CameraModel, backproject, view_pose, view_poses
from gainfield.keyframe import Keyframe, load_keyframes
from gainfield.noise import frame_rng, noise_preset
from gainfield.rendering import GroundTruthRenderer, add_renderer, make_render_cameras, register_scene
from gainfield.scene import load_scene
from gainfield.vehicle import QuadrotorConfig, camera_pose, hover_state, make_quadrotor_plant
from gainfield.systems.vehicle_geometry import VehicleGeometry


def test_hover_at_hover_thrust_stays_put():
    params = QuadrotorConfig()
    builder = DiagramBuilder()
    plant = builder.AddSystem(make_quadrotor_plant(params))
    thrust = builder.AddSystem(ConstantVectorSource(np.full(4, params.hover_thrust)))
    builder.Connect(thrust.get_output_port(0), plant.get_input_port(0))
    diagram = builder.Build()
    sim = Simulator(diagram)
    x0 = hover_state([1.0, -2.0, 3.0], 0.7)
    plant.GetMyMutableContextFromRoot(sim.get_mutable_context()).SetContinuousState(x0)
    sim.AdvanceTo(5.0)
    x = plant.GetMyContextFromRoot(sim.get_context()).get_continuous_state_vector().CopyToVector()
    assert np.max(np.abs(x - x0)) < 1e-9


def test_ten_percent_less_thrust_falls_a_tenth_of_free_fall():
    """At 0.9 x the hover thrust the net force is 0.1 m g down: after 1 s the vehicle has
    dropped 0.5 x 0.981 x 1^2 = 0.49 m, level and without drift."""
    params = QuadrotorConfig()
    builder = DiagramBuilder()
    plant = builder.AddSystem(make_quadrotor_plant(params))
    thrust = builder.AddSystem(ConstantVectorSource(np.full(4, 0.9 * params.hover_thrust)))
    builder.Connect(thrust.get_output_port(0), plant.get_input_port(0))
    sim = Simulator(builder.Build())
    x0 = hover_state([1.0, -2.0, 3.0], 0.7)
    plant.GetMyMutableContextFromRoot(sim.get_mutable_context()).SetContinuousState(x0)
    sim.AdvanceTo(1.0)
    x = plant.GetMyContextFromRoot(sim.get_context()).get_continuous_state_vector().CopyToVector()
    assert x0[2] - x[2] == pytest.approx(0.5 * 0.1 * 9.81, rel=1e-3)
    assert x[8] == pytest.approx(-0.981, rel=1e-3)
    assert np.allclose(x[[0, 1, 3, 4, 5]], x0[[0, 1, 3, 4, 5]], atol=1e-9)


def _marker_scene(tmp_path, p_marker):
    """A small sphere (the marker) in front of a far wall."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
    sphere.apply_translation(p_marker)
    path = tmp_path / "marker.ply"
    sphere.export(str(path))
    o = tmp_path / "marker.yaml"
    o.write_text("start: {position: [0.0, 0.0, 1.0], yaw_deg: 0.0}\n"
                 "flight_volume: {min: [-5, -5, -5], max: [5, 5, 5]}\n"
                 "camera: {depth_max: 20.0}\n")
    return load_scene(path, overrides=o)


@pytest.mark.parametrize("roll,pitch,yaw,gimbal", [(0.0, 0.0, 0.3, -0.2), (0.25, -0.2, -0.6, 0.15)])
def test_gimbal_camera_sees_marker_at_predicted_pixel(tmp_path, roll, pitch, yaw, gimbal):
    """RgbdSensor on the gimbal frame, airframe tilted: the marker lands where the pinhole
    model predicts from the stabilised camera pose (roll/pitch must not move the image)."""
    state = hover_state([0.2, -0.1, 1.0], yaw)
    state[3], state[4] = roll, pitch
    camera = CameraModel(160, 120, math.radians(67.38))
    X_WC_expected = view_pose(camera_pose(state, gimbal)[:3, 3], yaw, gimbal)
    p_C = np.array([0.35, -0.2, 2.5])  # marker in the camera frame
    p_W = X_WC_expected[:3, :3] @ p_C + X_WC_expected[:3, 3]
    scene = _marker_scene(tmp_path, p_W)

    builder = DiagramBuilder()
    sg = builder.AddSystem(SceneGraph())
    add_renderer(sg, scene)
    register_scene(sg, scene)
    vg = builder.AddSystem(VehicleGeometry(sg, camera))
    builder.Connect(vg.get_output_port(0), sg.get_source_pose_port(vg.source_id))
    xs = builder.AddSystem(ConstantVectorSource(state))
    ps = builder.AddSystem(ConstantVectorSource([gimbal]))
    builder.Connect(xs.get_output_port(0), vg.state_input)
    builder.Connect(ps.get_output_port(0), vg.pitch_input)
    color, depth = make_render_cameras(camera, 0.1, 20.0)
    sensor = builder.AddSystem(RgbdSensor(vg.camera_frame_id, RigidTransform(), color, depth))
    builder.Connect(sg.get_query_output_port(), sensor.query_object_input_port())
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    d = sensor.depth_image_32F_output_port().Eval(sensor.GetMyContextFromRoot(ctx)).data[:, :, 0]
    X_WC = sensor.body_pose_in_world_output_port().Eval(sensor.GetMyContextFromRoot(ctx)).GetAsMatrix4()
    assert np.allclose(X_WC, X_WC_expected, atol=1e-12)
    v, u = np.nonzero(np.isfinite(d))
    assert len(u) > 3, "marker must be visible"
    predicted = camera.project(p_C)
    assert abs(u.mean() - predicted[0]) < 1.0 and abs(v.mean() - predicted[1]) < 1.0
    # Camera looks along the heading with the commanded pitch, whatever roll/pitch.
    assert X_WC[:3, 2] @ np.array([math.cos(gimbal) * math.cos(yaw), math.cos(gimbal) * math.sin(yaw),
                                   math.sin(gimbal)]) == pytest.approx(1.0)
    assert abs(X_WC[2, 0]) < 1e-12, "camera x axis stays horizontal (no roll)"


def _wall(tmp_path, distance):
    wall = trimesh.creation.box(extents=(0.05, 300, 300))
    wall.apply_translation((distance + 0.025, 0, 0))
    path = tmp_path / "wall.stl"
    wall.export(str(path))
    o = tmp_path / "wall.yaml"
    o.write_text("start: {position: [0.0, 0.0, 0.0], yaw_deg: 0.0}\n"
                 "flight_volume: {min: [-5, -5, -5], max: [5, 5, 5]}\ncamera: {depth_max: 20.0}\n"
                 "vehicle_clearance: 0.2\n")
    return load_scene(path, overrides=o)


def test_depth_of_a_plane_is_exact_and_tilted_plane_backprojects_exactly(tmp_path):
    scene = _wall(tmp_path, 3.0)
    camera = CameraModel(80, 60, math.radians(67.38))
    r = GroundTruthRenderer(scene, camera)
    _, depth = r.render(view_pose([0, 0, 0], 0.0, 0.0))
    assert np.max(np.abs(depth - 3.0)) < 1e-5
    X = view_pose([0.1, 0.2, -0.1], 0.45, -0.3)
    _, depth = r.render(X)
    pts = backproject(depth, camera, X)
    assert len(pts) == 80 * 60
    assert np.max(np.abs(pts[:, 0] - 3.0)) < 1e-4, "pixel rays must match the pinhole model"


@pytest.mark.parametrize("preset,distance", [("realsense_l515", 4.0), ("velodyne_vlp16", 60.0)])
def test_depth_noise_has_the_presets_spread(tmp_path, preset, distance):
    scene = _wall(tmp_path, distance)
    scene.config.camera.depth_max = 100.0
    camera = CameraModel(200, 150, math.radians(67.38))
    _, depth = GroundTruthRenderer(scene, camera).render(view_pose([0, 0, 0], 0.0, 0.0))
    model = noise_preset(preset)
    noisy = model.apply(depth, frame_rng(7, 1.25))
    err = noisy.astype(float) - depth.astype(float)
    assert abs(err.mean()) < 3 * model.sigma(distance) / math.sqrt(err.size)
    assert err.std() == pytest.approx(model.sigma(distance), rel=0.03)
    again = model.apply(depth, frame_rng(7, 1.25))
    assert np.array_equal(noisy, again), "seeded"
    assert not np.array_equal(noisy, model.apply(depth, frame_rng(8, 1.25)))


def test_noise_keeps_invalid_returns_invalid():
    d = np.array([[0.0, np.inf, 2.0, 5.0]], np.float32)
    out = noise_preset("realsense_l515").apply(d, np.random.default_rng(0))
    assert out[0, 0] == 0.0 and np.isinf(out[0, 1]) and np.all(out[0, 2:] > 0)
    with pytest.raises(ValueError, match="unknown depth-noise preset 'kinect'"):
        noise_preset("kinect")


def test_keyframe_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    kf = Keyframe(rng.integers(0, 255, (6, 8, 3), dtype=np.uint8),
                  np.where(rng.random((6, 8)) < 0.2, np.inf, rng.random((6, 8))).astype(np.float32),
                  view_pose([1, 2, 3], 0.3, -0.1), CameraModel(8, 6).K, 1.5, 3)
    kf.save(tmp_path)
    (back,) = load_keyframes(tmp_path)
    assert np.array_equal(back.rgb, kf.rgb) and np.array_equal(back.depth, kf.depth)
    assert np.allclose(back.X_WC, kf.X_WC) and back.time == 1.5 and back.index == 3
    assert back.camera().focal == pytest.approx(CameraModel(8, 6).focal)


def test_gimbal_pitch_is_clamped_to_its_range(cabin):
    from pydrake.geometry import SceneGraph as SG

    sg = SG()
    vg = VehicleGeometry(sg, CameraModel(8, 8), pitch_limits=(-30.0, 20.0))
    ctx = vg.CreateDefaultContext()
    vg.state_input.FixValue(ctx, hover_state([0, 0, 1], 0.0))
    for cmd, expected in ((-1.2, -30.0), (0.1, math.degrees(0.1)), (0.9, 20.0)):
        vg.pitch_input.FixValue(ctx, [cmd])
        X = vg.get_output_port(0).Eval(ctx).value(vg.camera_frame_id).GetAsMatrix4()
        pitch = math.degrees(math.asin(X[2, 2]))
        assert pitch == pytest.approx(expected, abs=1e-9)


def test_view_poses_is_view_pose_of_each_view():
    rng = np.random.default_rng(3)
    p, yaw, pitch = rng.normal(size=(20, 3)), rng.uniform(-4, 4, 20), rng.uniform(-1.5, 1.5, 20)
    batch = view_poses(p, yaw, pitch)
    assert batch.shape == (20, 4, 4)
    assert np.array_equal(batch, np.array([view_pose(p[i], yaw[i], pitch[i]) for i in range(20)]))
