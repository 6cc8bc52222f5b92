"""Typed description of a scene, loaded from YAML with Drake's ``yaml_load_typed``.

Unknown or mistyped fields are errors that name the field (Drake's YAML loader does
that).  Units: metres, degrees where a field's name ends in ``_deg``.
"""

import dataclasses
import math
import typing


@dataclasses.dataclass
class BoxConfig:
    """An axis-aligned box in the world frame."""

    min: typing.List[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    max: typing.List[float] = dataclasses.field(default_factory=lambda: [1.0, 1.0, 1.0])


@dataclasses.dataclass
class StartConfig:
    """The vehicle's start: position of the body origin and heading."""

    position: typing.List[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 1.0])
    yaw_deg: float = 0.0


@dataclasses.dataclass
class PlanningConfig:
    """Per-scene planning parameters (the paper's Table III, plus the reference code's)."""

    l_s: float = 3.0        # sampling radius around the current position (m)
    l_res: float = 0.1      # coarse TSDF voxel size (m)
    l_step: float = 0.2     # A* lattice step (m)
    d_n: float = 0.5        # near field of the depth camera for the TSDF (m)
    d_f: float = 6.0        # far field: rays without return clear space up to here (m)
    n_pitch: int = 3
    n_yaw: int = 5
    pitch_range_deg: float = 10.0   # total pitch spread of the candidate directions
    yaw_range_deg: float = 20.0     # total yaw spread (object scenes), ignored if full circle
    full_yaw_circle: bool = False   # indoor scenes: yaws spread over the full circle
    d_min: float = 2.5
    d_max: float = 4.5
    l_view: float = 2.0     # one view every l_view metres of planned path
    goal_tolerance: float = 0.5
    truncation: float = 0.5  # TSDF truncation distance (m)
    inflation: float = 0.6   # safety inflation of occupied space (m)


@dataclasses.dataclass
class SceneCameraConfig:
    width: int = 400
    height: int = 400
    fov_y_deg: float = 67.38
    depth_min: float = 0.1
    depth_max: float = 10.0
    pitch_min_deg: float = -80.0   # gimbal limits (elevation of the optical axis)
    pitch_max_deg: float = 60.0


@dataclasses.dataclass
class HeldOutConfig:
    """How the held-out evaluation views are made, and how they are split.

    The ``count`` views are split in two interleaved halves that cover the same region
    alike: the odd-numbered views are the *validation* set (every benchmark, sweep and
    tuned default reads these), the even-numbered ones the *test* set (read only by the
    final evaluation of ``gainfield.evaluation``).  Both are fixed per scene: they do not
    depend on the mission's seed.

    ``hemisphere``: ``count`` views evenly spread (Fibonacci lattice) over the upper
    hemisphere of ``radius`` around the scene centre, looking at it; elevations from
    ``min_elevation_deg`` to 90 degrees.
    ``free_space``: ``count`` seeded random views in the flight volume, at least
    ``clearance`` from every surface, with random yaw and a pitch in +-``max_pitch_deg``.
    """

    kind: str = "hemisphere"
    count: int = 320               # 160 test views: s.e.m. of the PSNR ~0.14 dB at the 1.75 dB spread measured on the cabin
    radius: float = 3.0
    min_elevation_deg: float = 5.0
    clearance: float = 1.0
    max_pitch_deg: float = 30.0
    seed: int = 0


@dataclasses.dataclass
class LightConfig:
    """A directional light fixed in the world frame (direction the light travels)."""

    direction: typing.List[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, -1.0])
    intensity: float = 1.0


@dataclasses.dataclass
class SceneConfig:
    name: str = ""
    kind: str = "object"            # "object" (flown around) or "indoor" (flown inside)
    geometry: str = ""              # mesh or Drake model file, relative to the YAML file
    geometry_color: typing.List[float] = dataclasses.field(
        default_factory=lambda: [0.7, 0.7, 0.7, 1.0])  # for meshes without material
    flight_volume: BoxConfig = dataclasses.field(default_factory=BoxConfig)
    evaluation_box: BoxConfig = dataclasses.field(default_factory=BoxConfig)
    scene_center: typing.List[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    start: StartConfig = dataclasses.field(default_factory=StartConfig)
    planning: PlanningConfig = dataclasses.field(default_factory=PlanningConfig)
    view_budget: int = 28
    camera: SceneCameraConfig = dataclasses.field(default_factory=SceneCameraConfig)
    depth_noise: str = "realsense_l515"
    heldout: HeldOutConfig = dataclasses.field(default_factory=HeldOutConfig)
    lights: typing.List[LightConfig] = dataclasses.field(default_factory=list)
    background_rgb: typing.List[float] = dataclasses.field(
        default_factory=lambda: [0.8, 0.9, 1.0])
    completion_threshold: float = 0.01   # metres, for the completion ratio
    fine_voxel: float = 0.0              # fine-TSDF voxel (m) of the reference fusion and
                                         # the volumetric baselines; 0: l_res / 10
    vehicle_clearance: float = 0.3       # collision radius of the vehicle (m)
    up_axis: str = "z"                   # the mesh file's up axis: "z" (Drake's) or "y" (as
                                         # many OBJ exporters write); a y-up mesh is turned
                                         # +90 deg about x.  glTF is y-up by its spec and is
                                         # always turned: the field applies to .obj/.ply/.stl

    def fov_y(self) -> float:
        return math.radians(self.camera.fov_y_deg)
