"""The vehicle-in-scene part of every closed-loop diagram.

``add_flight_stack`` wires, into a DiagramBuilder: SceneGraph with the scene and the VTK
renderer, Drake's QuadrotorPlant, VehicleGeometry (airframe + gimbal camera frame), an
RgbdSensor on the camera frame, DepthNoise, the TrajectoryTracker and Capture, plus
Meshcat visualisation and the flown trace when a Meshcat is given.  The caller connects
a planner (any system with an abstract ``Plan`` output) to ``tracker.plan_input``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.math import RigidTransform
from pydrake.systems.primitives import LogVectorOutput
from pydrake.systems.sensors import RgbdSensor

from gainfield.camera import CameraModel
from gainfield.control import TrackerLimits
from gainfield.noise import noise_preset
from gainfield.plan import KeyframeLog
from gainfield.rendering import add_renderer, make_render_cameras, register_scene
from gainfield.scene import Scene
from gainfield.vehicle import QuadrotorParams, make_quadrotor_plant
from gainfield.systems.capture import Capture, CaptureTolerance
from gainfield.systems.depth_noise import DepthNoise
from gainfield.systems.trace_visualizer import TraceVisualizer
from gainfield.systems.trajectory_tracker import TrajectoryTracker
from gainfield.systems.vehicle_geometry import VehicleGeometry


@dataclasses.dataclass
class FlightStack:
    scene_graph: SceneGraph
    plant: object
    geometry: VehicleGeometry
    sensor: RgbdSensor
    noise: DepthNoise
    tracker: TrajectoryTracker
    capture: Capture
    trace: TraceVisualizer
    log: KeyframeLog
    camera: CameraModel
    params: QuadrotorParams
    logger: object = None   # VectorLogSink of the plant's state (the flown trajectory)

    def trajectory(self, root_context) -> np.ndarray:
        """(N, 4): time, x, y, z of the flown trajectory, as logged."""
        log = self.logger.FindLog(root_context)
        return np.column_stack([log.sample_times(), log.data()[:3].T]) if log.num_samples() else \
            np.zeros((0, 4))


def add_flight_stack(builder, scene: Scene, camera: CameraModel | None = None,
                     noise: str | None = None, seed: int = 0,
                     limits: TrackerLimits = TrackerLimits(),
                     tolerance: CaptureTolerance = CaptureTolerance(),
                     params: QuadrotorParams = QuadrotorParams(), meshcat=None,
                     recording: bool = False, publish_period: float = 0.05,
                     view_timeout: float = 6.0) -> FlightStack:
    camera = camera or scene.camera_model()
    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.set_name("scene_graph")
    add_renderer(scene_graph, scene)
    register_scene(scene_graph, scene)

    plant = builder.AddSystem(make_quadrotor_plant(params))
    plant.set_name("quadrotor")
    size = max(1.0, scene.config.vehicle_clearance / 0.3)  # draw the vehicle visibly in big scenes
    cam_cfg = scene.config.camera
    geometry = builder.AddSystem(VehicleGeometry(
        scene_graph, camera, params, airframe_scale=size,
        pitch_limits=(cam_cfg.pitch_min_deg, cam_cfg.pitch_max_deg)))
    geometry.set_name("vehicle_geometry")
    builder.Connect(plant.get_output_port(0), geometry.state_input)
    builder.Connect(geometry.get_output_port(0), scene_graph.get_source_pose_port(geometry.source_id))

    c = scene.config.camera
    color_camera, depth_camera = make_render_cameras(camera, c.depth_min, c.depth_max)
    sensor = builder.AddSystem(RgbdSensor(geometry.camera_frame_id, RigidTransform(),
                                          color_camera, depth_camera))
    sensor.set_name("rgbd_sensor")
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())

    noise_system = builder.AddSystem(DepthNoise(noise_preset(noise or scene.config.depth_noise),
                                                camera.width, camera.height, seed))
    noise_system.set_name("depth_noise")
    builder.Connect(sensor.depth_image_32F_output_port(), noise_system.depth_input)

    log = KeyframeLog()
    p0, yaw0 = scene.start_pose()
    tracker = builder.AddSystem(TrajectoryTracker(p0, yaw0, limits, params, view_timeout,
                                                  log=log))
    tracker.set_name("trajectory_tracker")
    builder.Connect(plant.get_output_port(0), tracker.state_input)
    builder.Connect(tracker.GetOutputPort("rotor_thrusts"), plant.get_input_port(0))
    builder.Connect(tracker.GetOutputPort("gimbal_pitch"), geometry.pitch_input)

    capture = builder.AddSystem(Capture(camera, tolerance, log=log))
    capture.set_name("capture")
    builder.Connect(plant.get_output_port(0), capture.state_input)
    builder.Connect(tracker.GetOutputPort("active_view"), capture.view_input)
    builder.Connect(sensor.color_image_output_port(), capture.color_input)
    builder.Connect(noise_system.GetOutputPort("noisy_depth_image"), capture.depth_input)
    builder.Connect(sensor.body_pose_in_world_output_port(), capture.pose_input)
    builder.Connect(capture.GetOutputPort("capture_count"), tracker.capture_input)

    logger = LogVectorOutput(plant.get_output_port(0), builder, publish_period=0.1)
    logger.set_name("trajectory_log")
    trace = builder.AddSystem(TraceVisualizer(meshcat, recording=recording))
    trace.set_name("trace")
    builder.Connect(plant.get_output_port(0), trace.state_input)
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat,
            MeshcatVisualizerParams(publish_period=publish_period, role=Role.kIllustration))
    return FlightStack(scene_graph, plant, geometry, sensor, noise_system, tracker, capture,
                       trace, log, camera, params, logger)


def initial_state(scene: Scene):
    from gainfield.vehicle import hover_state

    p0, yaw0 = scene.start_pose()
    return hover_state(p0, yaw0)
