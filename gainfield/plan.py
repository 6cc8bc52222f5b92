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

    def since(self, count: int, upto: int | None = None) -> list[Keyframe]:
        """The keyframes from ``count`` on (up to ``upto``, exclusive: the count a
        Context holds, so a consumer sees the log as of its Context, not later captures)."""
        return self.keyframes[count:upto]

    def clear(self) -> None:
        self.keyframes.clear()
        self.missed.clear()


class StaleHandleError(RuntimeError):
    """A Handle read from a Context whose version of a shared object is not the object's."""


class Handle:
    """A read-only reference to a heavy object (a map, a model, a keyframe log) with a
    version number, for Drake ports.

    Drake copies port values (and deep-copies Python abstract values); a Handle's copies
    share the referenced object, so passing a map or a model between systems costs
    nothing.  Consumers must not modify ``obj``.  ``version`` comes from the producer's
    Context (its state), so an output is a function of the Context: an append-only log
    is read up to that version (``KeyframeLog.since(n, upto=version)``), and an object
    that changes in place (the map, the NeRF) is read with :meth:`get`, which refuses a
    Context from another time rather than silently hand out the object as it is now.
    """

    __slots__ = ("obj", "version")

    def __init__(self, obj=None, version: int = 0):
        self.obj = obj
        self.version = version

    def __copy__(self):
        return Handle(self.obj, self.version)

    def __deepcopy__(self, memo):
        return Handle(self.obj, self.version)

    def get(self):
        """``obj``, checked to be at this Handle's version (objects with a ``version``)."""
        current = getattr(self.obj, "version", None)
        if current is not None and current != self.version:
            raise StaleHandleError(f"{type(self.obj).__name__} is at version {current}, the Context "
                                   f"holds {self.version}: the object is shared, not copied, and only "
                                   f"the Context of the present can read it")
        return self.obj

    def __repr__(self):
        return f"Handle({type(self.obj).__name__}, version={self.version})"
