"""TrajectoryTracker: turns the current plan into rotor thrusts and a gimbal pitch.

Inputs: ``state`` (12), ``plan`` (abstract :class:`~gainfield.plan.Plan`), and
``capture_count`` (1, keyframes captured so far).  Outputs: ``rotor_thrusts`` (4, N),
``gimbal_pitch`` (1, rad), ``active_view`` (an :data:`ActiveView`: the running number of
the view being held, or -1 when none, and its x, y, z, yaw, pitch) and ``plan_progress``
(a :data:`PlanProgress`: plan id, views done in this plan, done = 1 when it is finished).
Read them by name: ``ActiveView(port.Eval(context)).number``.

A 50 Hz unrestricted update runs a small state machine over the plan's waypoints: fly a
leg (a quintic that starts from the current reference state, see gainfield.control),
then at a view hold until a keyframe was captured (at least ``hold_time``, at most
``view_timeout`` s, after which the view is recorded as missed).  The thrusts are
computed continuously by the geometric controller from the state and the reference
evaluated at the context time.  A new plan id restarts from the current reference, so
the reference never jumps.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from gainfield.control import (GeometricController, ReferenceTrajectory, TrackerConfig,
                               hold_trajectory)
from gainfield.plan import KeyframeLog, Plan
from gainfield.vehicle import QuadrotorConfig


ActiveView = namedview("ActiveView", ["number", "x", "y", "z", "yaw", "pitch"])
"""The view being held: ``number`` < 0 means none (the other fields are then 0)."""

PlanProgress = namedview("PlanProgress", ["plan_id", "views_done", "done"])
"""Progress through the current plan: ``done`` is 1 when every waypoint was flown."""


def no_view() -> ActiveView:
    v = ActiveView.Zero()
    v.number = -1.0
    return v


def view_held(view) -> bool:
    return ActiveView(view).number >= 0


def plan_done(progress) -> bool:
    return PlanProgress(progress).done > 0.5


@dataclasses.dataclass
class _TrackerState:
    plan_id: int = -1
    next_index: int = 0          # index of the waypoint the current leg flies to
    leg: ReferenceTrajectory | None = None
    holding_since: float | None = None
    count_at_hold: int = 0
    views_done: int = 0
    views_total: int = 0
    done: bool = True
    view_number: int = -1        # running number of the view being held (or -1)
    views_seen: int = 0          # running count of views reached over the mission


class TrajectoryTracker(LeafSystem):
    def __init__(self, start_position, start_yaw: float, limits: TrackerConfig = TrackerConfig(),
                 params: QuadrotorConfig = QuadrotorConfig(), view_timeout: float = 6.0,
                 update_period: float = 0.02, log: KeyframeLog | None = None):
        super().__init__()
        self._limits = limits
        self._controller = GeometricController(params)
        self._view_timeout = view_timeout
        self._log = log
        start = _TrackerState(leg=hold_trajectory(0.0, np.asarray(start_position, float),
                                                  float(start_yaw), 0.0))
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(start))
        self.state_input = self.DeclareVectorInputPort("state", 12)
        self.plan_input = self.DeclareAbstractInputPort("plan", AbstractValue.Make(Plan()))
        self.capture_input = self.DeclareVectorInputPort("capture_count", 1)
        self.DeclarePeriodicUnrestrictedUpdateEvent(update_period, 0.0, self.UpdateLeg)
        tracker_state = {self.abstract_state_ticket(self._state_index)}
        self.DeclareVectorOutputPort(
            "rotor_thrusts", 4, self.CalcThrusts,
            prerequisites_of_calc=tracker_state | {self.state_input.ticket(), self.time_ticket()})
        self.DeclareVectorOutputPort("gimbal_pitch", 1, self.CalcPitch,
                                     prerequisites_of_calc=tracker_state | {self.time_ticket()})
        self.DeclareVectorOutputPort("active_view", len(ActiveView._fields), self.CalcActiveView,
                                     prerequisites_of_calc=tracker_state | {self.time_ticket()})
        self.DeclareVectorOutputPort("plan_progress", len(PlanProgress._fields), self.CalcProgress,
                                     prerequisites_of_calc=tracker_state)

    # -- helpers ---------------------------------------------------------------------------
    def _tstate(self, context) -> _TrackerState:
        return context.get_abstract_state(self._state_index).get_value()

    @staticmethod
    def _reference(ts: _TrackerState, t: float):
        return ts.leg.sample(t)

    def _start_leg(self, ts: _TrackerState, plan: Plan, t: float) -> None:
        p, v, a, yaw, _, pitch = ts.leg.sample(t)
        w = plan.waypoints[ts.next_index]
        ts.leg = ReferenceTrajectory(t, p, v, a, yaw, pitch, [w], dataclasses.replace(
            self._limits, hold_time=0.0))
        ts.holding_since = None

    # -- events ----------------------------------------------------------------------------
    def UpdateLeg(self, context, state):
        ts = copy.copy(self._tstate(context))
        t = context.get_time()
        plan: Plan = self.plan_input.Eval(context)
        count = int(self.capture_input.Eval(context)[0])
        if plan.plan_id != ts.plan_id:
            ts.plan_id = plan.plan_id
            ts.next_index = 0
            ts.views_done = 0
            ts.views_total = plan.num_views
            ts.done = len(plan.waypoints) == 0
            ts.view_number = -1
            if not ts.done:
                self._start_leg(ts, plan, t)
        elif not ts.done and t >= ts.leg.t_end:
            w = plan.waypoints[ts.next_index]
            advance = True
            if w.view:
                if ts.holding_since is None:
                    ts.holding_since = t
                    ts.count_at_hold = count
                    ts.view_number = ts.views_seen
                captured = count > ts.count_at_hold
                waited = t - ts.holding_since
                timed_out = waited >= self._view_timeout
                advance = (captured and waited >= self._limits.hold_time) or timed_out
                if advance:
                    ts.views_seen += 1
                    ts.views_done += 1
                    ts.view_number = -1
                    if timed_out and not captured and self._log is not None:
                        self._log.missed.append((plan.plan_id, ts.next_index))
            if advance:
                ts.next_index += 1
                if ts.next_index >= len(plan.waypoints):
                    ts.done = True
                else:
                    self._start_leg(ts, plan, t)
        state.get_mutable_abstract_state(self._state_index).set_value(ts)

    # -- outputs ---------------------------------------------------------------------------
    def CalcThrusts(self, context, output):
        ts = self._tstate(context)
        p, v, a, yaw, yaw_rate, _ = self._reference(ts, context.get_time())
        x = self.state_input.Eval(context)
        output.SetFromVector(self._controller.thrusts(x, p, v, a, yaw, yaw_rate))

    def CalcPitch(self, context, output):
        ts = self._tstate(context)
        output.SetFromVector([self._reference(ts, context.get_time())[5]])

    def CalcActiveView(self, context, output):
        ts = self._tstate(context)
        if ts.view_number < 0 or ts.leg is None:
            output.SetFromVector(no_view()[:])
            return
        w = ts.leg.waypoints[-1]
        view = ActiveView([float(ts.view_number), *w.position, w.yaw, w.pitch])
        output.SetFromVector(view[:])

    def CalcProgress(self, context, output):
        ts = self._tstate(context)
        progress = PlanProgress.Zero()
        progress.plan_id = float(ts.plan_id)
        progress.views_done = float(ts.views_done)
        progress.done = 1.0 if ts.done else 0.0
        output.SetFromVector(progress[:])
