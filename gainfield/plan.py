"""The plan handed from a planner to the tracker, and the log of captured keyframes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from gainfield.control import Waypoint
from gainfield.keyframe import Keyframe


@dataclasses.dataclass
class Plan:
    """Waypoints to fly through in order; those with ``view=True`` are captured.

    ``plan_id`` increases with every new plan (0 = no plan yet: hover).  ``status`` is a
    short word ("ok", "no candidate views", "goal unreachable", "done", ...).
    """

    plan_id: int = 0
    waypoints: list = dataclasses.field(default_factory=list)
    status: str = "ok"
    info: dict = dataclasses.field(default_factory=dict)

    @property
    def num_views(self) -> int:
        return sum(1 for w in self.waypoints if w.view)


def views_to_plan(plan_id: int, views, status: str = "ok") -> Plan:
    """A plan that flies straight from view to view; ``views`` are (p_WC, yaw, pitch)."""
    return Plan(plan_id, [Waypoint(np.asarray(p, float), float(y), float(pt), view=True)
                          for p, y, pt in views], status)


def circle_views(center, radius: float, height: float, count: int, start_angle: float = 0.0):
    """``count`` views on a horizontal circle around ``center``, looking at it."""
    c = np.asarray(center, float)
    views = []
    for k in range(count):
        a = start_angle + 2 * math.pi * k / count
        p = np.array([c[0] + radius * math.cos(a), c[1] + radius * math.sin(a), height])
        d = c - p
        views.append((p, math.atan2(d[1], d[0]), math.atan2(d[2], math.hypot(d[0], d[1]))))
    return views


class KeyframeLog:
    """Append-only list of captured keyframes, shared by reference between systems.

    Systems hold it as a member (Drake would deep-copy it as abstract state) and pass it
    as a read-only handle on an output port; consumers remember how many they have used.
    ``missed`` records the views that timed out without a capture.
    """

    def __init__(self):
        self.keyframes: list[Keyframe] = []
        self.missed: list[tuple[int, int]] = []

    def __len__(self) -> int:
        return len(self.keyframes)

    def append(self, keyframe: Keyframe) -> None:
        self.keyframes.append(keyframe)

    def since(self, count: int) -> list[Keyframe]:
        return self.keyframes[count:]

    def clear(self) -> None:
        self.keyframes.clear()
        self.missed.clear()


class Handle:
    """A read-only reference to a heavy object (a map, a model, a keyframe log) with a
    version number, for Drake ports.

    Drake copies port values (and deep-copies Python abstract values); a Handle's copies
    share the referenced object, so passing a map or a model between systems costs
    nothing.  Consumers must not modify ``obj``; ``version`` tells them when it changed.
    """

    __slots__ = ("obj", "version")

    def __init__(self, obj=None, version: int = 0):
        self.obj = obj
        self.version = version

    def __copy__(self):
        return Handle(self.obj, self.version)

    def __deepcopy__(self, memo):
        return Handle(self.obj, self.version)

    def __repr__(self):
        return f"Handle({type(self.obj).__name__}, version={self.version})"
