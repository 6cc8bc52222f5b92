"""The planner interface: what a view path planner receives each step, what it returns, and
how a mission finds one by name.  No Drake.

A planner is a class derived from :class:`ViewPathPlanner`, built once per mission from a
:class:`PlannerSetup` (the camera, the flight volume, the scene's planning parameters, the
seed) and asked for one step at a time with a :class:`PlanRequest` (the vehicle's pose, the
coarse occupancy map, the implicit model if the mission trains one, the keyframes captured so
far, the view budget left).  It returns a :class:`StepResult`: the path from the vehicle's
position (a polyline the vehicle flies as given) and the views to capture along it, in order,
the goal last.  ``gainfield.systems.view_path_planner.ViewPathPlannerSystem`` wraps any
planner in one Drake LeafSystem (seed views, budget, stuck detection, timing), so the
gain-field variants V1..V6, the volumetric baselines AEP and IPP and a user's own planner fly
in the same Diagram, vehicle, camera, budget and evaluation.

``gainfield mission --method NAME`` picks one: ``V1``..``V6`` (Table I of the paper), ``AEP``,
``IPP`` (Table II), or ``my_package.module:MyPlanner`` (any importable ViewPathPlanner
subclass).  A minimal planner::

    import numpy as np
    from gainfield.camera import look_at
    from gainfield.planning import StepResult, View, ViewPathPlanner

    class RandomFreeViews(ViewPathPlanner):
        uses_model = False                   # no NeRF needed: the mission skips training it

        def plan(self, request):
            rng = np.random.default_rng(self.setup.seed + request.step)
            vol, p = request.occupancy, request.position
            for _ in range(100):             # a free point within 1 m, reachable in a line
                q = np.clip(p + rng.uniform(-1, 1, 3), self.setup.flight_lo, self.setup.flight_hi)
                if self.free_segment(vol, p, q):
                    view = View(q, *look_at(q, self.setup.scene_center))
                    return StepResult("ok", np.array([p, q]), [view], goal=view, reached_goal=True)
            return StepResult("no free view", np.array([p]), [])

A result with no views ends the mission ("done: <status>").
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Callable, Sequence

import numpy as np


@dataclasses.dataclass
class View:
    """A camera view: position (world, m), yaw and gimbal pitch (rad), and its gain."""

    position: np.ndarray
    yaw: float
    pitch: float
    gain: float = 0.0


@dataclasses.dataclass
class StepResult:
    """What one planning step produced.  Only ``status``, ``path`` and ``views`` are
    required of a planner; the rest are diagnostics the mission records when present."""

    status: str
    path: np.ndarray                      # (P, 3) positions from p_s to the goal, flown as given
    views: list                           # View objects along the path, goal last
    samples: np.ndarray = None            # (N, 3) sampled locations
    sample_gains: np.ndarray = None       # (N,) normalised gains of their best direction
    sample_views: list = None             # best View per sample
    goal: View | None = None
    fit_r2: float = float("nan")
    timing: dict = dataclasses.field(default_factory=dict)
    n_query: int = 0
    expansions: int = 0
    reached_goal: bool = False
    radius_used: float = 0.0
    # Diagnostics any planner may fill (recorded per step in metrics.json).
    extra: dict = dataclasses.field(default_factory=dict)

    def path_length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.path, axis=0), axis=1))) if len(self.path) > 1 else 0.0


@dataclasses.dataclass(frozen=True)
class PlannerSetup:
    """What a planner is built with, once per mission."""

    camera: object                        # gainfield.camera.CameraModel of the RGB-D sensor
    flight_lo: np.ndarray                 # the flight volume (m): stay inside it
    flight_hi: np.ndarray
    scene_center: np.ndarray              # the scene's centre (object scenes look at it)
    planning: object                      # the scene's gainfield.scene_config.PlanningConfig
    d_far: float                          # depth camera far field (m)
    indoor: bool                          # an indoor scene (full yaw circle, no centre to look at)
    seed: int = 0
    options: object = None                # the scenario's ScenarioPlannerConfig
    scene: object = None                  # the gainfield.scene.Scene (its config; never its ground truth)


@dataclasses.dataclass(frozen=True)
class PlanRequest:
    """What a planner receives at each step.  Everything is read-only."""

    position: np.ndarray                  # vehicle position (3,)
    yaw: float                            # vehicle yaw (rad)
    state: np.ndarray                     # the plant's 12-state (position, rpy, velocities)
    occupancy: object                     # gainfield.tsdf.TsdfVolume: the coarse map (states, weights, ray casts)
    model: object                         # the gainfield.nerf.Nerf being trained, or None
    keyframes: Sequence                   # gainfield.keyframe.Keyframe captured so far
    budget_left: int                      # views the mission may still capture
    step: int                             # 1 for the first planning step after the seed views


class ViewPathPlanner:
    """Base class of every planner.  Subclasses implement :meth:`plan`.

    ``uses_model``: the planner reads ``request.model`` (the NeRF); a mission of a planner
    that does not trains no NeRF, and its reconstruction is the fine TSDF of the keyframes
    (the volumetric baselines).  ``name`` labels it in the results."""

    name: str = "planner"
    uses_model: bool = True

    def __init__(self, setup: PlannerSetup):
        self.setup = setup

    def plan(self, request: PlanRequest) -> StepResult:
        raise NotImplementedError(f"{type(self).__name__}.plan")

    def free_segment(self, vol, a, b) -> bool:
        """A segment a -> b (3,) the vehicle may fly in the occupancy map ``vol``: inside
        the flight volume and free at the scene's inflation radius
        (:meth:`gainfield.tsdf.TsdfVolume.free_at`: away from occupied and from unobserved
        space).  From a start inside that margin (usual: the space behind the camera is
        unobserved, and the map grows around the vehicle) free through empty voxels and
        never deeper into either margin, as the gain-field planners leave such a start;
        otherwise every segment from it would be blocked."""
        from gainfield.planner import edges_free

        lo = np.asarray(self.setup.flight_lo, float)
        hi = np.asarray(self.setup.flight_hi, float)
        inflation = float(self.setup.planning.inflation)
        a, b = np.asarray(a, float)[None], np.asarray(b, float)[None]
        if not np.all((b[0] >= lo - 1e-9) & (b[0] <= hi + 1e-9)):
            return False
        escape = ~vol.free_at(a, inflation)
        return bool(edges_free(vol, a, b, inflation, escape)[0])


def _gain_field(variant: str) -> Callable[[PlannerSetup], ViewPathPlanner]:
    def make(setup: PlannerSetup) -> ViewPathPlanner:
        from gainfield.planner import GainFieldPlanner

        return GainFieldPlanner.from_setup(setup, variant)
    return make


def _volumetric(name: str) -> Callable[[PlannerSetup], ViewPathPlanner]:
    def make(setup: PlannerSetup) -> ViewPathPlanner:
        from gainfield import volumetric

        return getattr(volumetric, name).from_setup(setup)
    return make


# The built-in methods: Table I's variants and Table II's volumetric baselines.
METHODS: dict[str, Callable[[PlannerSetup], ViewPathPlanner]] = {
    **{f"V{k}": _gain_field(f"V{k}") for k in range(1, 7)},
    "AEP": _volumetric("AepPlanner"),
    "IPP": _volumetric("IppPlanner"),
}


class MethodError(ValueError):
    """A method name that names no built-in method and no importable planner class."""


def planner_class(method: str):
    """The class named by ``module:Class`` (a user's planner), checked to be a
    ViewPathPlanner."""
    module_name, _, attr = method.partition(":")
    if not module_name or not attr:
        raise MethodError(f"method '{method}' is not one of {sorted(METHODS)} nor of the form "
                          f"'package.module:PlannerClass'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise MethodError(f"method '{method}': cannot import module '{module_name}' ({e})") from e
    cls = getattr(module, attr, None)
    if cls is None:
        raise MethodError(f"method '{method}': module '{module_name}' has no '{attr}'")
    if not (isinstance(cls, type) and issubclass(cls, ViewPathPlanner)):
        raise MethodError(f"method '{method}': '{attr}' is not a subclass of "
                          f"gainfield.planning.ViewPathPlanner")
    return cls


def check_method(method: str) -> None:
    """Raises MethodError unless ``method`` names a built-in method or a planner class."""
    if method not in METHODS:
        planner_class(method)


def method_uses_model(method: str) -> bool:
    if method in ("AEP", "IPP"):
        return False
    if method in METHODS:
        return True
    return bool(getattr(planner_class(method), "uses_model", True))


def make_planner(method: str, setup: PlannerSetup) -> ViewPathPlanner:
    """The planner called ``method`` for a mission with ``setup``."""
    if method in METHODS:
        return METHODS[method](setup)
    return planner_class(method)(setup)
