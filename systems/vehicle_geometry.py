"""VehicleGeometry: the airframe and the stabilised gimbal camera frame in SceneGraph.

Inputs: ``state`` (12, QuadrotorPlant state), ``gimbal_pitch`` (1, rad, elevation; clamped to
the gimbal's range ``pitch_limits`` in degrees).
Output: ``geometry_pose`` (FramePoseVector) for two frames, ``vehicle_body`` (the
airframe, at X_WB) and ``gimbal_camera`` (the camera frame C, +z along the optical axis,
following the heading and the commanded pitch, not the airframe's roll and pitch).
The airframe mesh (``models/vehicle/quadrotor.obj``) and a wire frustum on the camera
frame have the illustration role only, so the onboard camera never sees the vehicle.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (Box, FramePoseVector, GeometryFrame, GeometryInstance,
                              IllustrationProperties, Mesh, Rgba)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from gainfield.camera import CameraModel
from gainfield.vehicle import QuadrotorConfig, camera_pose, rpy_to_rotation

AIRFRAME_OBJ = Path(__file__).resolve().parent.parent / "models" / "vehicle" / "quadrotor.obj"


def _frustum_edges(camera: CameraModel, depth: float):
    """Thin boxes along the 8 edges of a frustum of ``depth`` metres in frame C."""
    hx = depth * (0.5 * camera.width) / camera.focal
    hy = depth * (0.5 * camera.height) / camera.focal
    corners = [np.array([sx * hx, sy * hy, depth]) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    edges = [(np.zeros(3), c) for c in corners]
    edges += [(corners[i], corners[(i + 1) % 4]) for i in range(4)]
    out = []
    for a, b in edges:
        d = b - a
        length = float(np.linalg.norm(d))
        z = d / length
        x = np.cross(z, [0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        X = RigidTransform(RotationMatrix(np.stack([x, y, z], axis=1)), 0.5 * (a + b))
        out.append((X, Box(0.008 * depth, 0.008 * depth, length)))
    return out


class VehicleGeometry(LeafSystem):
    @staticmethod
    def AddToBuilder(builder, state_port, scene_graph, camera: CameraModel,
                     params: QuadrotorConfig = QuadrotorConfig(), **kwargs) -> "VehicleGeometry":
        """Adds the vehicle's geometry to ``builder`` (as Drake's QuadrotorGeometry does):
        registers it with ``scene_graph``, reads the plant's state from ``state_port``
        and drives the frames' poses; the ``gimbal_pitch`` input is the caller's."""
        geometry = builder.AddSystem(VehicleGeometry(scene_graph, camera, params, **kwargs))
        geometry.set_name("vehicle_geometry")
        builder.Connect(state_port, geometry.state_input)
        builder.Connect(geometry.get_output_port(0), scene_graph.get_source_pose_port(geometry.source_id))
        return geometry

    def __init__(self, scene_graph, camera: CameraModel,
                 params: QuadrotorConfig = QuadrotorConfig(), frustum_depth: float = 0.4,
                 airframe_scale: float = 1.0, pitch_limits=(-80.0, 60.0)):
        super().__init__()
        self._params = params
        self._pitch_lo, self._pitch_hi = (math.radians(a) for a in pitch_limits)
        self.source_id = scene_graph.RegisterSource("vehicle")
        self.body_frame_id = scene_graph.RegisterFrame(self.source_id,
                                                       GeometryFrame("vehicle_body"))
        self.camera_frame_id = scene_graph.RegisterFrame(self.source_id,
                                                         GeometryFrame("gimbal_camera"))
        airframe = GeometryInstance(RigidTransform(), Mesh(str(AIRFRAME_OBJ), airframe_scale),
                                    "airframe")
        airframe.set_illustration_properties(IllustrationProperties())
        scene_graph.RegisterGeometry(self.source_id, self.body_frame_id, airframe)
        for k, (X, shape) in enumerate(_frustum_edges(camera, frustum_depth * airframe_scale)):
            edge = GeometryInstance(X, shape, f"frustum_{k}")
            props = IllustrationProperties()
            props.AddProperty("phong", "diffuse", Rgba(1.0, 0.55, 0.0, 1.0))
            edge.set_illustration_properties(props)
            scene_graph.RegisterGeometry(self.source_id, self.camera_frame_id, edge)

        self.state_input = self.DeclareVectorInputPort("state", 12)
        self.pitch_input = self.DeclareVectorInputPort("gimbal_pitch", 1)
        self.DeclareAbstractOutputPort("geometry_pose",
                                       lambda: AbstractValue.Make(FramePoseVector()),
                                       self.CalcFramePoses)

    def CalcFramePoses(self, context, output):
        x = self.state_input.Eval(context)
        # The gimbal's mechanical range (scene camera config) bounds the commanded pitch.
        pitch = float(np.clip(self.pitch_input.Eval(context)[0], self._pitch_lo, self._pitch_hi))
        poses = output.get_mutable_value()
        poses.clear()
        X_WB = np.eye(4)
        X_WB[:3, :3] = rpy_to_rotation(x[3:6])
        X_WB[:3, 3] = x[:3]
        poses.set_value(self.body_frame_id, RigidTransform(X_WB))
        poses.set_value(self.camera_frame_id, RigidTransform(camera_pose(x, pitch, self._params)))
