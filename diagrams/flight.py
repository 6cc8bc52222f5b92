"""The flight station: the vehicle in its scene, as one Diagram with named ports.

``MakeFlightStation(scenario, scene)`` (or ``FlightStation(scene, ...)`` for a caller
without a scenario, such as the demo) builds, as in manipulation's ``station.py``:
SceneGraph with the scene and the VTK renderer, Drake's QuadrotorPlant, VehicleGeometry
(airframe + gimbal camera frame, added with ``VehicleGeometry.AddToBuilder`` as Drake's
``QuadrotorGeometry`` is), an RgbdSensor on the camera frame, DepthNoise, the
TrajectoryTracker, Capture, a log of the plant's state (the flown trajectory), and, when
a Meshcat is given, its visualisation and the flown trace.

Exported ports (by name):

- input ``plan``: the Plan to fly (any planner's);
- outputs ``state`` (12: the plant's), ``keyframes`` (Handle to the KeyframeLog),
  ``capture_count`` (1), ``plan_progress`` (PlanProgress), ``active_view`` (ActiveView),
  ``color_image``, ``depth_image`` (with noise), ``camera_pose`` (X_WC) and
  ``query_object`` (SceneGraph's).

The station keeps its systems as attributes (``plant``, ``tracker``, ``capture``, ...)
for setting the initial state and reading members such as the keyframe log.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput
from pydrake.systems.sensors import RgbdSensor

from gainfield.camera import CameraModel
from gainfield.control import TrackerConfig
from gainfield.noise import noise_preset
from gainfield.plan import KeyframeLog
from gainfield.rendering import add_renderer, make_render_cameras, register_scene
from gainfield.scene import Scene
from gainfield.vehicle import QuadrotorConfig, make_quadrotor_plant
from gainfield.systems.capture import Capture, CaptureConfig
from gainfield.systems.depth_noise import DepthNoise
from gainfield.systems.trace_visualizer import TraceVisualizer
from gainfield.systems.trajectory_tracker import TrajectoryTracker
from gainfield.systems.vehicle_geometry import VehicleGeometry


class FlightStation(Diagram):
    def __init__(self, scene: Scene, camera: CameraModel | None = None, noise: str | None = None,
                 seed: int = 0, limits: TrackerConfig = TrackerConfig(),
                 tolerance: CaptureConfig = CaptureConfig(),
                 params: QuadrotorConfig = QuadrotorConfig(), meshcat=None,
                 recording: bool = False, publish_period: float = 0.05,
                 view_timeout: float = 6.0):
        super().__init__()
        self.scene = scene
        self.camera = camera = camera or scene.camera_model()
        self.params = params
        builder = DiagramBuilder()
        self.scene_graph = scene_graph = builder.AddSystem(SceneGraph())
        scene_graph.set_name("scene_graph")
        add_renderer(scene_graph, scene)
        register_scene(scene_graph, scene)

        self.plant = plant = builder.AddSystem(make_quadrotor_plant(params))
        plant.set_name("quadrotor")
        cam_cfg = scene.config.camera
        self.geometry = geometry = VehicleGeometry.AddToBuilder(
            builder, plant.get_output_port(0), scene_graph, camera, params,
            airframe_scale=max(1.0, scene.config.vehicle_clearance / 0.3),  # visible in big scenes
            pitch_limits=(cam_cfg.pitch_min_deg, cam_cfg.pitch_max_deg))

        color_camera, depth_camera = make_render_cameras(camera, cam_cfg.depth_min, cam_cfg.depth_max)
        self.sensor = sensor = builder.AddSystem(RgbdSensor(
            geometry.camera_frame_id, RigidTransform(), color_camera, depth_camera))
        sensor.set_name("rgbd_sensor")
        builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())

        self.noise = noise_system = builder.AddSystem(DepthNoise(
            noise_preset(noise or scene.config.depth_noise), camera.width, camera.height, seed))
        noise_system.set_name("depth_noise")
        builder.Connect(sensor.depth_image_32F_output_port(), noise_system.depth_input)

        self.log = log = KeyframeLog()
        p0, yaw0 = scene.start_pose()
        self.tracker = tracker = builder.AddSystem(TrajectoryTracker(p0, yaw0, limits, params,
                                                                     view_timeout, log=log))
        tracker.set_name("trajectory_tracker")
        builder.Connect(plant.get_output_port(0), tracker.state_input)
        builder.Connect(tracker.GetOutputPort("rotor_thrusts"), plant.get_input_port(0))
        builder.Connect(tracker.GetOutputPort("gimbal_pitch"), geometry.pitch_input)

        self.capture = capture = builder.AddSystem(Capture(camera, tolerance, log=log))
        capture.set_name("capture")
        builder.Connect(plant.get_output_port(0), capture.state_input)
        builder.Connect(tracker.GetOutputPort("active_view"), capture.view_input)
        builder.Connect(sensor.color_image_output_port(), capture.color_input)
        builder.Connect(noise_system.GetOutputPort("noisy_depth_image"), capture.depth_input)
        builder.Connect(sensor.body_pose_in_world_output_port(), capture.pose_input)
        builder.Connect(capture.GetOutputPort("capture_count"), tracker.capture_input)

        self.logger = LogVectorOutput(plant.get_output_port(0), builder, publish_period=0.1)
        self.logger.set_name("trajectory_log")
        self.trace = builder.AddSystem(TraceVisualizer(meshcat, recording=recording))
        self.trace.set_name("trace")
        builder.Connect(plant.get_output_port(0), self.trace.state_input)
        if meshcat is not None:
            MeshcatVisualizer.AddToBuilder(
                builder, scene_graph, meshcat,
                MeshcatVisualizerParams(publish_period=publish_period, role=Role.kIllustration))

        builder.ExportInput(tracker.plan_input, "plan")
        builder.ExportOutput(plant.get_output_port(0), "state")
        builder.ExportOutput(capture.GetOutputPort("keyframes"), "keyframes")
        builder.ExportOutput(capture.GetOutputPort("capture_count"), "capture_count")
        builder.ExportOutput(tracker.GetOutputPort("plan_progress"), "plan_progress")
        builder.ExportOutput(tracker.GetOutputPort("active_view"), "active_view")
        builder.ExportOutput(sensor.color_image_output_port(), "color_image")
        builder.ExportOutput(noise_system.GetOutputPort("noisy_depth_image"), "depth_image")
        builder.ExportOutput(sensor.body_pose_in_world_output_port(), "camera_pose")
        builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
        builder.BuildInto(self)
        self.set_name("flight_station")

    def set_initial_state(self, root_context) -> None:
        """The vehicle hovering at the scene's start pose."""
        self.plant.GetMyMutableContextFromRoot(root_context).SetContinuousState(
            initial_state(self.scene))

    def trajectory(self, root_context) -> np.ndarray:
        """(N, 4): time, x, y, z of the flown trajectory, as logged."""
        log = self.logger.FindLog(root_context)
        if not log.num_samples():
            return np.zeros((0, 4))
        return np.column_stack([log.sample_times(), log.data()[:3].T])


def MakeFlightStation(s, scene: Scene, meshcat=None) -> FlightStation:
    """The flight station of a resolved Scenario ``s`` (diagrams.scenario): its camera
    scale, depth noise, seed, tracker limits and capture tolerances, as they will fly."""
    camera = scene.camera_model()
    if s.image_scale != 1.0:
        camera = camera.scaled(s.image_scale)
    limits = TrackerConfig(max_speed=s.tracker.max_speed, max_acceleration=s.tracker.max_acceleration,
                           max_yaw_rate=s.tracker.max_yaw_rate, hold_time=s.tracker.hold_time)
    tol = CaptureConfig(position=s.capture.position, yaw_deg=s.capture.yaw_deg, speed=s.capture.speed)
    return FlightStation(scene, camera=camera, noise=s.depth_noise, seed=s.seed, limits=limits,
                         tolerance=tol, meshcat=meshcat, recording=meshcat is not None,
                         view_timeout=s.tracker.view_timeout)


def initial_state(scene: Scene):
    from gainfield.vehicle import hover_state

    p0, yaw0 = scene.start_pose()
    return hover_state(p0, yaw0)
