"""The mission scenario: everything one closed-loop run needs, as data.

Load with :func:`load_scenario` (Drake's ``yaml_load_typed``; an unknown or mistyped field
is an error that names the file and the field).  Every field has a default, so a YAML
file only lists what it changes; ``gainfield mission`` options override the file.
"""

import dataclasses
import typing


@dataclasses.dataclass
class ScenarioTrackerConfig:
    max_speed: float = 0.0            # m/s; 0: the scene's (1 m/s x scene scale, at most 8)
    max_acceleration: float = 0.0     # m/s^2; 0: the scene's (1 m/s^2 x scene scale, at most 4)
    max_yaw_rate: float = 1.0         # rad/s
    hold_time: float = 0.5            # s at each view once captured
    view_timeout: float = 6.0         # s waiting for a capture before the view is missed


@dataclasses.dataclass
class ScenarioCaptureConfig:
    position: float = 0.0             # m; 0: the scene's (0.1 m x scene scale)
    yaw_deg: float = 3.0
    speed: float = 0.0                # m/s; 0: the scene's (0.1 m/s x scene scale)


@dataclasses.dataclass
class ScenarioNerfConfig:
    """Training schedule, deterministic in simulated time: ``iterations`` steps every
    ``period`` simulated seconds while flying, plus ``final_iterations`` before the
    evaluation."""

    period: float = 1.0
    iterations: int = 10
    # Chosen on validation views (benchmarks/schedule_benchmark.py on the cabin V6 seed 0
    # run, 24 views): +0 / 500 / 1000 / 2000 after the 500 it had gave 24.30 / 24.52 / 24.64 /
    # 24.78 dB and Acc 2.15 / 2.12 / 1.91 / 1.70 cm, at 55 ms a step on 2 cores.
    final_iterations: int = 2500
    # The final training's learning rates decay geometrically to final_lr_end x their base
    # over the last final_lr_decay_fraction of it.  Off by default: on the validation views
    # of the cabin V6 seeds 0-2, 0.1 over all of it gave +0.31 dB PSNR but a worse surface on
    # every seed (C.R. -0.015 to -0.040, Acc +0.06 to +0.29 cm); see the README.
    final_lr_end: float = 1.0
    final_lr_decay_fraction: float = 1.0
    # Weight of the depth loss |D^ - D| / far (NerfConfig.w_depth).  Chosen on validation
    # views (40 a scene, paired; V6 seed 0, whole missions, 2026-12-17): 0.5 -> 5 gave cabin
    # PSNR -0.02 +- 0.47 dB (no change), depth L1 -1.5 +- 0.7 cm, and childroom +2.3 +- 1.0 dB,
    # depth L1 -16 +- 8 cm; at 0.5 the depth term was small beside the colour loss (a Gaussian NLL).
    w_depth: float = 5.0
    # Weight of the planes' total variation (NerfConfig.w_tv; 0: none).  Chosen on validation
    # views (benchmarks/nerf_benchmark.py --iterations 1900 4400 --views 24, the cabin's 28
    # ring keyframes, paired): 0 / 1e-3 / 1e-2 / 0.1 / 1 gave 24.83 / 25.42 / 26.39 / 26.69 /
    # 26.50 dB (0.1: +1.86 +- 0.60 over none), depth L1 4.28 / 4.01 / 3.52 / 3.45 / 3.42 cm.
    w_tv: float = 0.1
    rays_per_step: int = 1024
    resolutions: typing.List[int] = dataclasses.field(default_factory=lambda: [128, 512])
    channels: int = 8
    uncertainty_rays: int = 1000
    # The planes' share of each axis given to the evaluation box grown by its margin
    # (NerfConfig.focus_share; 0: uniform planes over the field's box).
    focus_share: float = 0.0
    # Strata of the query renders (evaluation, meshes) over [near, far] and in the surface
    # band (NerfConfig.query_coarse / query_surface; 0: the training's 8 / 16).  Chosen on
    # validation views of stored missions (README, "Query strata"): 8 / 16 -> 32 / 24 gave
    # cabin +1.03 / +1.21 / +0.93 dB (seeds 0-2), childroom +0.28, alexander +1.11.
    query_coarse: int = 32
    query_surface: int = 24


@dataclasses.dataclass
class ScenarioPlannerConfig:
    n_loc: int = 100
    top_k: int = 3
    filter_rays: int = 200
    uncertainty_rays: int = 400       # rays a candidate view (paper: 1000; PlannerConfig's default)
    mlp_width: int = 64
    mlp_layers: int = 8
    mlp_epochs: int = 300
    lambda_gain: float = 0.5
    lambda_rank: float = 1.5
    seed_views: int = 5
    max_expansions: int = 20000
    gain_check_samples: int = 20      # held-back locations that measure g_phi's ranking (0: off)
    gain_fit_fraction: float = 1.0    # share of the samples g_phi is fitted on (1: all, the paper)


@dataclasses.dataclass
class EvaluationConfig:
    """The final evaluation and the per-step curve (``gainfield.evaluation``).  The views
    are the scene's fixed test split, whatever the seed."""

    test_views: int = 0               # 0: all of the scene's test views; k: k evenly spread
    mesh_method: str = "fused_depth"  # NeRF surface: fused rendered depth, or "density" (iso-surface)
    mesh_resolution: float = 0.0      # metres, for "density"; 0: the scene's l_res / 5
    points: int = 300_000             # ground-truth surface samples in the evaluation box
    per_step: bool = True             # the final protocol after planning steps ...
    per_step_every: int = 4           # ... every this many steps (and after the final training) ...
    per_step_views: int = 16          # ... on this many evenly spread test views ...
    per_step_pixels: int = 4000       # ... this many fixed random pixels of each (0: all)
    images_saved: int = 4
    fine_tsdf: bool = True            # the fine-TSDF reference of the same keyframes


@dataclasses.dataclass
class Scenario:
    # Old field names a YAML file may still use (gainfield.config_io maps them).
    __aliases__: typing.ClassVar[dict] = {"variant": "method"}

    scene: str = "cabin"              # shipped name, scene YAML, mesh or SDF/URDF path
    scene_overrides: str = ""         # optional YAML of scene fields
    up_axis: str = ""                 # "": the scene's (z unless it says y); "y" or "z"
    method: str = "V6"                # V1..V6 (Table I), AEP, IPP (Table II), or package.module:Planner
    seed: int = 0
    view_budget: int = 0              # 0: the scene's (28, 40, 28)
    sim_time_limit: float = 900.0     # simulated seconds
    image_scale: float = 1.0          # camera resolution factor (0.25: 100 x 100)
    depth_noise: str = ""             # "" : the scene's preset
    torch_threads: int = 0            # 0: all cores
    device: str = "auto"              # "auto", "cpu" or "cuda"
    tracker: ScenarioTrackerConfig = dataclasses.field(default_factory=ScenarioTrackerConfig)
    capture: ScenarioCaptureConfig = dataclasses.field(default_factory=ScenarioCaptureConfig)
    nerf: ScenarioNerfConfig = dataclasses.field(default_factory=ScenarioNerfConfig)
    planner: ScenarioPlannerConfig = dataclasses.field(default_factory=ScenarioPlannerConfig)
    evaluation: EvaluationConfig = dataclasses.field(default_factory=EvaluationConfig)


def scene_scale(scene) -> float:
    """How much larger than the cabin a scene is flown: its sampling radius l_s over the
    cabin's 3 m (at least 1)."""
    return max(1.0, scene.config.planning.l_s / 3.0)


def scene_motion_defaults(scene) -> dict:
    """The tracker limits and capture tolerances a scene is flown with unless a scenario
    sets them: the cabin's 1 m/s, 1 m/s^2, 0.1 m and 0.1 m/s, scaled with the scene (speed
    at most 8x, acceleration at most 4x)."""
    k = scene_scale(scene)
    return {"tracker.max_speed": 1.0 * min(k, 8.0), "tracker.max_acceleration": 1.0 * min(k, 4.0),
            "capture.position": 0.1 * k, "capture.speed": 0.1 * k}


def resolve_scenario(s: Scenario, scene) -> Scenario:
    """A copy of ``s`` with every value left to the scene or the machine written out: the
    scenario that runs, recorded in ``metrics.json`` (re-running it reproduces the mission:
    resolving a resolved scenario changes nothing).  Fields at 0 / "" / "auto" become: the
    view budget and depth-noise preset of the scene, the tracker limits and capture
    tolerances of :func:`scene_motion_defaults`, the NeRF mesh resolution l_res / 5, all
    cores for torch, and cuda where available for ``device``."""
    import copy
    import os

    r = copy.deepcopy(s)
    if r.view_budget == 0:
        r.view_budget = scene.config.view_budget
    if not r.depth_noise:
        r.depth_noise = scene.config.depth_noise
    if not r.up_axis:
        r.up_axis = scene.config.up_axis
    for field, value in scene_motion_defaults(scene).items():
        if get_field(r, field) == 0:
            set_field(r, field, value)
    if r.evaluation.mesh_resolution == 0:
        r.evaluation.mesh_resolution = scene.config.planning.l_res / 5.0
    if r.torch_threads == 0:
        r.torch_threads = max(1, os.cpu_count() or 1)
    if r.device == "auto":
        import torch

        r.device = "cuda" if torch.cuda.is_available() else "cpu"
    return r


def make_quick(s: Scenario) -> Scenario:
    """``gainfield mission --quick``: the same mission, small and fast to try things
    (100 x 100 images, short training, 30 candidate locations, 8 test views, 20k surface
    points); changes ``s`` in place and returns it."""
    s.image_scale = min(s.image_scale, 0.25)
    s.nerf.final_iterations = min(s.nerf.final_iterations, 100)
    s.nerf.iterations = min(s.nerf.iterations, 5)
    s.evaluation.test_views = 8 if s.evaluation.test_views == 0 else min(s.evaluation.test_views, 8)
    s.evaluation.per_step_views = min(s.evaluation.per_step_views, 2)
    s.evaluation.points = min(s.evaluation.points, 20000)
    s.planner.n_loc = min(s.planner.n_loc, 30)
    s.planner.mlp_epochs = min(s.planner.mlp_epochs, 100)
    return s


BUILT_IN = {"default": lambda s: s, "quick": make_quick}


def load_scenario(filename=None, defaults: Scenario | None = None, name: str | None = None,
                  text: str | None = None) -> Scenario:
    """The scenario of ``filename`` (a YAML of Scenario fields; with ``name``, a YAML of named
    scenarios and the one called ``name``; with no file, ``name`` picks a built-in one:
    "default" or "quick"), then the YAML ``text`` applied on top (``--scenario-text``)."""
    from gainfield.config_io import ConfigError, load_typed, load_typed_text

    base = defaults if defaults is not None else Scenario()
    if filename is not None:
        base = load_typed(Scenario, filename, defaults=base, key=name)
    elif name is not None:
        if name not in BUILT_IN:
            raise ConfigError(f"--scenario-name: no built-in scenario '{name}'; expected one of "
                              f"{sorted(BUILT_IN)} (or give --scenario FILE of named scenarios)")
        base = BUILT_IN[name](base)
    if text:
        base = load_typed_text(Scenario, text, defaults=base, source="--scenario-text")
    return base


# Field rules beyond their types (which load_scenario checks): (dotted field, test,
# what is expected, a value that breaks it: the tests set each in turn).
def _positive(x):
    return x > 0


def _non_negative(x):
    return x >= 0


RULES = [
    ("seed", lambda x: 0 <= x < 2**32, "in [0, 2^32)", -1),
    ("view_budget", _non_negative, ">= 0 (0: the scene's)", -1),
    ("image_scale", lambda x: 0 < x <= 1, "in (0, 1]", 1.5),
    ("sim_time_limit", _positive, "> 0 simulated seconds", 0.0),
    ("torch_threads", _non_negative, ">= 0 (0: all cores)", -2),
    ("device", lambda x: x in ("auto", "cpu", "cuda"), "auto, cpu or cuda", "gpu"),
    ("tracker.max_speed", _non_negative, ">= 0 m/s (0: the scene's)", -1.0),
    ("tracker.max_acceleration", _non_negative, ">= 0 m/s^2 (0: the scene's)", -1.0),
    ("tracker.max_yaw_rate", _positive, "> 0 rad/s", 0.0),
    ("tracker.hold_time", _non_negative, ">= 0 s", -0.5),
    ("tracker.view_timeout", _positive, "> 0 s", 0.0),
    ("capture.position", _non_negative, ">= 0 m (0: the scene's)", -0.1),
    ("capture.yaw_deg", _positive, "> 0 degrees", -3.0),
    ("capture.speed", _non_negative, ">= 0 m/s (0: the scene's)", -0.1),
    ("nerf.period", _positive, "> 0 simulated seconds", 0.0),
    ("nerf.iterations", _non_negative, ">= 0", -1),
    ("nerf.final_iterations", _non_negative, ">= 0", -5),
    ("nerf.final_lr_end", lambda x: 0 < x <= 1, "in (0, 1] (1: no decay)", 0.0),
    ("nerf.final_lr_decay_fraction", lambda x: 0 < x <= 1, "in (0, 1]", 1.5),
    ("nerf.w_depth", _non_negative, ">= 0", -1.0),
    ("nerf.w_tv", _non_negative, ">= 0", -1e-3),
    ("nerf.rays_per_step", _positive, "> 0", 0),
    ("nerf.resolutions", lambda x: len(x) > 0 and all(r > 0 for r in x), "a non-empty list of positive ints", []),
    ("nerf.channels", _positive, "> 0", 0),
    ("nerf.uncertainty_rays", _positive, "> 0", 0),
    ("nerf.focus_share", lambda x: 0 <= x < 1, "in [0, 1) (0: uniform planes)", 1.0),
    ("nerf.query_coarse", _non_negative, ">= 0 (0: the training's n_coarse)", -1),
    ("nerf.query_surface", _non_negative, ">= 0 (0: the training's n_surface)", -1),
    ("planner.n_loc", _positive, "> 0 candidate locations", 0),
    ("planner.top_k", _positive, "> 0", 0),
    ("planner.filter_rays", _positive, "> 0", 0),
    ("planner.uncertainty_rays", _positive, "> 0", -4),
    ("planner.mlp_width", _positive, "> 0", 0),
    ("planner.mlp_layers", _positive, "> 0", 0),
    ("planner.mlp_epochs", _non_negative, ">= 0", -1),
    ("planner.lambda_gain", lambda x: 0 <= x <= 1, "in [0, 1] (the IP cost's gain weight)", 1.5),
    ("planner.lambda_rank", lambda x: x >= 1, ">= 1 (the A* heuristic's weight)", 0.5),
    ("planner.seed_views", _non_negative, ">= 0", -1),
    ("planner.max_expansions", _positive, "> 0", 0),
    ("planner.gain_check_samples", _non_negative, ">= 0 (0: off)", -1),
    ("planner.gain_fit_fraction", lambda x: 0 < x <= 1, "in (0, 1] (1: all samples)", 0),
    ("evaluation.test_views", _non_negative, ">= 0 (0: all)", -1),
    ("evaluation.mesh_method", lambda x: x in ("fused_depth", "density"), "fused_depth or density", "marching"),
    ("evaluation.mesh_resolution", _non_negative, ">= 0 m (0: the scene's l_res / 5)", -0.01),
    ("evaluation.points", _positive, "> 0", 0),
    ("evaluation.per_step_every", _positive, ">= 1 step", 0),
    ("evaluation.per_step_views", _non_negative, ">= 0", -1),
    ("evaluation.per_step_pixels", _non_negative, ">= 0 (0: all)", -1),
    ("evaluation.images_saved", _non_negative, ">= 0", -1),
]


def get_field(s, dotted: str):
    obj = s
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def set_field(s, dotted: str, value) -> None:
    *parents, last = dotted.split(".")
    obj = s
    for part in parents:
        obj = getattr(obj, part)
    setattr(obj, last, value)


def validate(s: Scenario, source: str = "scenario") -> None:
    """Checks every field's value (see RULES); an error names the source, the field, the
    value and what is expected."""
    from gainfield.config_io import ConfigError
    from gainfield.noise import PRESETS
    from gainfield.planning import MethodError, check_method

    try:
        check_method(s.method)
    except MethodError as e:
        raise ConfigError(f"{source}: field 'method': {e}") from e
    if s.up_axis not in ("", "y", "z"):
        raise ConfigError(f"{source}: field 'up_axis': '{s.up_axis}' is not one of '', 'y', 'z'")
    if s.depth_noise and s.depth_noise not in PRESETS:
        raise ConfigError(f"{source}: field 'depth_noise': '{s.depth_noise}' is not one of "
                          f"{sorted(PRESETS)} (or empty: the scene's preset)")
    for field, ok, expected, _ in RULES:
        value = get_field(s, field)
        if not ok(value):
            raise ConfigError(f"{source}: field '{field}' must be {expected}, got {value!r}")
    if s.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"{source}: field 'device' is 'cuda' but torch sees no CUDA device here "
                              f"(torch {torch.__version__}); use 'cpu' or 'auto'")
