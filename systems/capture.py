"""Capture: takes a keyframe when the vehicle holds a planned view within tolerance.

Inputs: ``state`` (12), ``active_view`` (an ActiveView, from the tracker), ``color_image``
(ImageRgba8U), ``depth_image`` (ImageDepth32F, with noise), ``camera_pose``
(RigidTransform X_WC of the sensor, the pose the vehicle really has).
Outputs: ``keyframes`` (a :class:`~gainfield.plan.Handle` to the shared
:class:`~gainfield.plan.KeyframeLog`) and ``capture_count`` (1).

A periodic update checks the tolerances (position, yaw, speed); only then are the images
evaluated, so the renderer runs once per captured view.  The keyframe list is a member
(not abstract state: Drake would deep-copy it at every update); ``reset`` clears it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from gainfield.camera import CameraModel
from gainfield.keyframe import Keyframe
from gainfield.plan import Handle, KeyframeLog
from gainfield.systems.trajectory_tracker import ActiveView


@dataclasses.dataclass
class CaptureConfig:
    position: float = 0.1     # m, body position to the view's waypoint
    yaw_deg: float = 3.0      # heading error
    speed: float = 0.1        # m/s


class Capture(LeafSystem):
    def __init__(self, camera: CameraModel, tolerance: CaptureConfig = CaptureConfig(),
                 period: float = 0.05, log: KeyframeLog | None = None,
                 on_capture=None):
        super().__init__()
        self._camera = camera
        self._tol = tolerance
        self.log = log if log is not None else KeyframeLog()
        self._on_capture = on_capture
        w, h = camera.width, camera.height
        self.state_input = self.DeclareVectorInputPort("state", 12)
        self.view_input = self.DeclareVectorInputPort("active_view", len(ActiveView._fields))
        self.color_input = self.DeclareAbstractInputPort("color_image",
                                                         AbstractValue.Make(ImageRgba8U(w, h)))
        self.depth_input = self.DeclareAbstractInputPort("depth_image",
                                                         AbstractValue.Make(ImageDepth32F(w, h)))
        self.pose_input = self.DeclareAbstractInputPort("camera_pose",
                                                        AbstractValue.Make(RigidTransform()))
        # Discrete state: [captured count, number of the last captured view].
        self._count_index = self.DeclareDiscreteState(BasicVector([0.0, -1.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self.CaptureIfHolding)
        self.DeclareAbstractOutputPort("keyframes", lambda: AbstractValue.Make(Handle()),
                                       self.CalcLog, prerequisites_of_calc={
                                           self.discrete_state_ticket(self._count_index)})
        self.DeclareVectorOutputPort("capture_count", 1, self.CalcCount,
                                     prerequisites_of_calc={
                                         self.discrete_state_ticket(self._count_index)})

    def reset(self) -> None:
        self.log.clear()

    def holding(self, state: np.ndarray, view: np.ndarray) -> bool:
        """True when the vehicle is within tolerance of the view being held."""
        view = ActiveView(view)
        if view.number < 0:
            return False
        dp = float(np.linalg.norm(state[:3] - np.array([view.x, view.y, view.z])))
        dyaw = abs((state[5] - view.yaw + math.pi) % (2 * math.pi) - math.pi)
        speed = float(np.linalg.norm(state[6:9]))
        return (dp < self._tol.position and math.degrees(dyaw) < self._tol.yaw_deg
                and speed < self._tol.speed)

    def CaptureIfHolding(self, context, discrete_state):
        count, last = context.get_discrete_state(self._count_index).get_value()
        view = ActiveView(self.view_input.Eval(context))
        if view.number < 0 or view.number == last:
            return
        state = self.state_input.Eval(context)
        if not self.holding(state, view[:]):
            return
        color = self.color_input.Eval(context)
        depth = self.depth_input.Eval(context)
        X_WC = self.pose_input.Eval(context).GetAsMatrix4()
        keyframe = Keyframe(np.array(color.data[:, :, :3], copy=True),
                            np.array(depth.data[:, :, 0], copy=True), X_WC, self._camera.K,
                            context.get_time(), len(self.log))
        self.log.append(keyframe)
        if self._on_capture is not None:
            self._on_capture(keyframe)
        discrete_state.get_mutable_vector(self._count_index).SetFromVector(
            [float(len(self.log)), view.number])

    def CalcLog(self, context, output):
        count = int(context.get_discrete_state(self._count_index).get_value()[0])
        output.set_value(Handle(self.log, count))  # the log as of this Context (append-only)

    def CalcCount(self, context, output):
        output.SetFromVector([context.get_discrete_state(self._count_index).get_value()[0]])
