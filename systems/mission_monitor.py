"""MissionMonitor: clearance along the flown trajectory, and the end of the mission.

Inputs: ``state`` (12); optionally ``capture_count`` (1), ``plan_progress`` (a
PlanProgress) and ``plan`` (the planner's Plan).  A periodic publish (``period`` s):

- records the distance from the vehicle's centre to the nearest ground-truth surface,
  checked at points along the segment flown since the last check (spaced at most half
  the collision radius, so no speed can jump through a thin wall between checks); below
  ``collision_radius`` it marks a collision with its time and position;
- ends the simulation (``EventStatus.ReachedTermination``, so one ``AdvanceTo`` to the
  time limit runs the whole mission) at a collision, when ``view_budget`` keyframes are
  captured and the plan is flown, or when the planner's plan says "done..." and is flown.
  ``outcome`` holds the reason ("collision", "view budget captured", "planner finished:
  ...").

Everything captured so far is kept: the mission writes it after ``AdvanceTo`` returns.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from gainfield.plan import Plan
from gainfield.systems.trajectory_tracker import PlanProgress


class MissionMonitor(LeafSystem):
    def __init__(self, distance_fn, collision_radius: float, view_budget: int | None = None,
                 period: float = 0.05):
        super().__init__()
        self._distance = distance_fn
        self.collision_radius = float(collision_radius)
        self.view_budget = view_budget
        self.min_clearance = math.inf
        self.min_clearance_at: tuple | None = None
        self.collision: dict | None = None
        self.outcome: str | None = None
        self._last: np.ndarray | None = None
        self.state_input = self.DeclareVectorInputPort("state", 12)
        self.capture_input = self.DeclareVectorInputPort("capture_count", 1)
        self.progress_input = self.DeclareVectorInputPort("plan_progress", len(PlanProgress._fields))
        self.plan_input = self.DeclareAbstractInputPort("plan", AbstractValue.Make(Plan()))
        self.DeclarePeriodicPublishEvent(period, 0.0, self.Check)

    @property
    def collided(self) -> bool:
        return self.collision is not None

    def reset(self) -> None:
        self.min_clearance = math.inf
        self.min_clearance_at = None
        self.collision = None
        self.outcome = None
        self._last = None

    def Check(self, context):
        p = np.array(self.state_input.Eval(context)[:3])
        last = p if self._last is None else self._last
        self._last = p
        n = 1 + int(math.ceil(np.linalg.norm(p - last) / (0.5 * self.collision_radius)))
        pts = last + np.linspace(0.0, 1.0, n)[:, None] * (p - last)
        dist = np.asarray(self._distance(pts), float)
        k = int(np.argmin(dist))
        d, p = float(dist[k]), pts[k]
        t = context.get_time()
        if d < self.min_clearance:
            self.min_clearance = d
            self.min_clearance_at = (t, p.tolist())
        if d < self.collision_radius and self.collision is None:
            self.collision = {"time": t, "position": p.tolist(), "clearance": d}
        self.outcome = self._outcome(context)
        if self.outcome is not None:
            return EventStatus.ReachedTermination(self, self.outcome)
        return EventStatus.Succeeded()

    def _outcome(self, context) -> str | None:
        if self.collided:
            return "collision"
        if self.view_budget is None or not self.progress_input.HasValue(context):
            return None
        if not PlanProgress(self.progress_input.Eval(context)).done > 0.5:
            return None
        if self.capture_input.HasValue(context) and \
                self.capture_input.Eval(context)[0] >= self.view_budget:
            return "view budget captured"
        if self.plan_input.HasValue(context):
            plan = self.plan_input.Eval(context)
            if plan.status.startswith("done"):
                return "planner finished: " + plan.status
        return None
