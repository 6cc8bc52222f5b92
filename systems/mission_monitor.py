"""MissionMonitor: clearance to the ground-truth surfaces along the flown trajectory.

Input ``state`` (12).  A periodic publish (``period`` s) records the distance from the
vehicle's centre to the nearest ground-truth surface, checked at points along the segment
flown since the last check (spaced at most half the collision radius, so no speed can
jump through a thin wall between checks); below ``collision_radius`` it marks a
collision with its time and position.  The mission's simulator monitor stops the run
then (``collided``), and everything captured so far is kept.  Checked along the whole
flight, not only at waypoints.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem


class MissionMonitor(LeafSystem):
    def __init__(self, distance_fn, collision_radius: float, period: float = 0.05):
        super().__init__()
        self._distance = distance_fn
        self.collision_radius = float(collision_radius)
        self.min_clearance = math.inf
        self.min_clearance_at: tuple | None = None
        self.collision: dict | None = None
        self._last: np.ndarray | None = None
        self.state_input = self.DeclareVectorInputPort("state", 12)
        self.DeclarePeriodicPublishEvent(period, 0.0, self.Check)

    @property
    def collided(self) -> bool:
        return self.collision is not None

    def reset(self) -> None:
        self.min_clearance = math.inf
        self.min_clearance_at = None
        self.collision = None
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
