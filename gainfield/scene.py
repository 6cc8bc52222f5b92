"""Scenes: shipped or user-supplied geometry with its YAML description and ground truth.

A :class:`Scene` is what every stage needs to know about the world: the geometry that
Drake renders (registered with SceneGraph as anchored geometry), the same geometry as a
``trimesh.Trimesh`` in the world frame W for ground truth, and the scene's parameters
(flight volume, evaluation box, planning parameters, camera, ...).

Supported inputs (``load_scene``):

- a shipped scene name (``cabin``, ``childroom``, ``alexander``) or a scene YAML file;
- a mesh file: ``.obj`` (with MTL and textures), ``.gltf``, ``.glb``, ``.ply``, ``.stl``;
- a Drake model file: ``.sdf``, ``.urdf`` (its visual geometry becomes the scene).

Drake 1.51's VTK renderer draws ``.obj`` (with normals) and ``.gltf``; everything else is
converted into a cache folder (``$GAINFIELD_CACHE`` or ``~/.cache/gainfield``) named by
the input's content hash.  glTF is y-up: Drake turns it to z-up on load, and the ground
truth applies the same rotation, so both always agree.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import shutil
from pathlib import Path

import numpy as np
import trimesh

from gainfield.camera import CameraModel, look_at, view_pose
from gainfield.scene_config import SceneConfig

SHIPPED_DIR = Path(__file__).resolve().parent.parent / "models" / "scenes"
if not SHIPPED_DIR.is_dir():  # installed as a wheel: models/ is gainfield/models
    SHIPPED_DIR = Path(__file__).resolve().parent / "models" / "scenes"

MESH_FORMATS = (".obj", ".gltf", ".glb", ".ply", ".stl")
MODEL_FORMATS = (".sdf", ".urdf")
SHIPPED_SCENES = ("cabin", "childroom", "alexander")

# Rotation that Drake applies to glTF content (y-up) to make it z-up: +90 deg about x.
R_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class SceneError(ValueError):
    """A scene could not be loaded; the message names the file and the problem."""


@dataclasses.dataclass
class RenderPart:
    """One piece of anchored render geometry.

    ``mesh_path`` is a file Drake's VTK renders (.obj with normals or .gltf), or None for a
    primitive given by ``primitive`` ("box" with ``size``, "sphere"/"cylinder" with
    ``size`` = [radius] / [radius, length]).  ``rgba`` is the diffuse colour used when the
    geometry has no material of its own.
    """

    name: str
    X_WG: np.ndarray
    mesh_path: Path | None = None
    scale: float = 1.0
    primitive: str | None = None
    size: tuple = ()
    rgba: tuple | None = None


def _cache_dir() -> Path:
    root = os.environ.get("GAINFIELD_CACHE") or os.path.join(Path.home(), ".cache", "gainfield")
    return Path(root)


def _file_hash(path: Path) -> str:
    h = hashlib.sha256()
    h.update(path.name.encode())
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def _obj_has_normals(path: Path) -> bool:
    with open(path, "r", errors="replace") as f:
        for line in f:
            if line.startswith("vn "):
                return True
    return False


def _has_own_material(render_path: Path) -> bool:
    """True when a render file brings its own materials (Drake then ignores ours)."""
    if render_path.suffix.lower() == ".gltf":
        return True
    with open(render_path, "r", errors="replace") as f:
        return any(line.startswith("mtllib") for line in f)


def _load_trimesh(path: Path, up_axis: str = "z") -> trimesh.Trimesh:
    """Loads any supported mesh file as one triangle mesh in Drake's frame convention
    (z up: glTF, y-up by its spec, is turned; so is a file loaded with ``up_axis="y"``).
    Non-finite vertices and a mesh of only zero-area faces are errors that say so."""
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except ImportError as e:  # a missing optional reader, not a bad file
        raise SceneError(f"{path}: reading this file needs the Python module '{e.name}', which is "
                         f"not installed (pip install {e.name or 'it'})") from e
    except Exception as e:  # trimesh raises many types for malformed files
        raise SceneError(f"{path}: could not be read as a mesh ({type(e).__name__}: {e})") from e
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise SceneError(f"{path}: the file holds no triangles (empty geometry)")
    vertices = np.asarray(loaded.vertices, float)
    bad = np.flatnonzero(~np.all(np.isfinite(vertices), axis=1))
    if len(bad):
        shown = ", ".join(str(int(i)) for i in bad[:5]) + (" ..." if len(bad) > 5 else "")
        raise SceneError(f"{path}: {len(bad)} vertices have NaN or infinite coordinates "
                         f"(0-based vertex indices {shown}); expected finite numbers")
    mesh = trimesh.Trimesh(vertices=vertices, faces=np.asarray(loaded.faces), process=False)
    if not np.any(mesh.area_faces > 0.0):
        raise SceneError(f"{path}: all {len(mesh.faces)} faces have zero area (degenerate "
                         f"geometry: nothing to render or reconstruct)")
    if path.suffix.lower() in (".gltf", ".glb"):
        mesh.vertices = mesh.vertices @ R_GLTF.T
    elif up_axis == "y":
        mesh.vertices = mesh.vertices @ R_GLTF.T
    return mesh


class SceneWarning(UserWarning):
    """Something in a scene that loads but is probably not what its author meant."""


def _check_up_axis(mesh: trimesh.Trimesh, path: Path, up_axis: str) -> None:
    """Warns when a z-up mesh's proportions suggest it was authored y-up: its thinnest
    extent lies along y, its base sits at y ~ 0 (a model standing on the y = 0 plane) and
    it reaches well below z = 0 (z is then a horizontal axis; a z-up wall, thin in y,
    stands on z ~ 0 and is not warned about)."""
    if up_axis != "z" or path.suffix.lower() in (".gltf", ".glb"):
        return
    lo, hi = mesh.bounds
    ext = hi - lo
    if (int(np.argmin(ext)) == 1 and ext[1] < 0.5 * ext[2] and abs(lo[1]) <= 0.05 * ext[1]
            and lo[2] < -0.05 * ext[2]):
        import warnings

        warnings.warn(f"{path}: the mesh looks y-up (extents x {ext[0]:.3g}, y {ext[1]:.3g}, "
                      f"z {ext[2]:.3g} m, its base at y = {lo[1]:.3g}); it is loaded z-up: set "
                      f"'up_axis: y' in the scene's YAML or overrides (--up-axis y) if it lies "
                      f"on its side", SceneWarning, stacklevel=3)


def _missing_material(render_path: Path) -> str | None:
    """The material library an OBJ names but that is not there (Drake then draws its
    default colour), or None."""
    if render_path.suffix.lower() != ".obj":
        return None
    with open(render_path, "r", errors="replace") as f:
        for line in f:
            if line.startswith("mtllib"):
                name = line.split(None, 1)[1].strip() if len(line.split()) > 1 else ""
                if not name or not (render_path.parent / name).exists():
                    return name or "(no name)"
    return None


def convert_for_renderer(path: Path) -> Path:
    """Returns a file Drake's VTK renderer draws that shows the same surfaces as ``path``.

    .obj with normals and .gltf are used as they are; an .obj without normals, .glb, .ply
    and .stl are converted (cached by content hash).  A .glb becomes a .gltf (same axes,
    materials and textures kept); .ply and .stl become an .obj with normals (their
    vertex colours, if any, are not kept: set ``geometry_color`` in the YAML).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".gltf" or (suffix == ".obj" and _obj_has_normals(path)):
        return path
    out_dir = _cache_dir() / "converted" / f"{path.stem}-{_file_hash(path)}"
    if suffix == ".glb":
        target = out_dir / f"{path.stem}.gltf"
        if not target.exists():
            try:
                scene = trimesh.load(str(path), force="scene")
            except Exception as e:
                raise SceneError(f"{path}: could not be read as glTF binary ({e})") from e
            if not scene.geometry:
                raise SceneError(f"{path}: the file holds no triangles (empty geometry)")
            files = trimesh.exchange.gltf.export_gltf(scene, merge_buffers=True)
            tmp = out_dir.with_name(out_dir.name + ".tmp")
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir(parents=True)
            for name, data in files.items():
                out_name = f"{path.stem}.gltf" if name == "model.gltf" else name
                if name == "model.gltf":
                    data = data.replace(b'"model.gltf"', f'"{path.stem}.gltf"'.encode())
                (tmp / out_name).write_bytes(data)
            shutil.rmtree(out_dir, ignore_errors=True)
            tmp.rename(out_dir)
        return target
    target = out_dir / f"{path.stem}.obj"
    if not target.exists():
        if suffix == ".obj":
            try:
                scene = trimesh.load(str(path), force="mesh")
            except Exception as e:
                raise SceneError(f"{path}: could not be read as OBJ ({e})") from e
        else:
            scene = _load_trimesh(path)
        if len(scene.faces) == 0:
            raise SceneError(f"{path}: the file holds no triangles (empty geometry)")
        tmp = out_dir.with_name(out_dir.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        scene.export(str(tmp / target.name), include_normals=True)
        shutil.rmtree(out_dir, ignore_errors=True)
        tmp.rename(out_dir)
    return target


def _parts_from_drake_model(path: Path) -> tuple[list[RenderPart], trimesh.Trimesh]:
    """Visual geometry of an SDF/URDF model at its default configuration."""
    from pydrake.geometry import Role, Box, Sphere, Cylinder, Mesh, Convex
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    try:
        Parser(plant).AddModels(str(path))
    except Exception as e:
        raise SceneError(f"{path}: Drake could not parse the model ({e})") from e
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    sg_context = scene_graph.GetMyContextFromRoot(context)
    query = scene_graph.get_query_output_port().Eval(sg_context)
    inspector = query.inspector()
    parts, meshes = [], []
    for gid in inspector.GetAllGeometryIds():
        if inspector.GetProperties(gid, Role.kIllustration) is None:
            continue
        shape = inspector.GetShape(gid)
        X_WG = query.GetPoseInWorld(gid).GetAsMatrix4()
        props = inspector.GetProperties(gid, Role.kIllustration)
        rgba = None
        if props.HasProperty("phong", "diffuse"):
            c = props.GetProperty("phong", "diffuse")
            rgba = (c.r(), c.g(), c.b(), c.a())
        name = inspector.GetName(gid).replace("::", "_")
        if isinstance(shape, (Mesh, Convex)):
            src = Path(shape.filename())
            scale = shape.scale() if hasattr(shape, "scale") else 1.0
            part = RenderPart(name, X_WG, mesh_path=convert_for_renderer(src), scale=scale,
                              rgba=rgba)
            m = _load_trimesh(src)
            m.vertices *= scale
        elif isinstance(shape, Box):
            part = RenderPart(name, X_WG, primitive="box",
                              size=(shape.width(), shape.depth(), shape.height()), rgba=rgba)
            m = trimesh.creation.box(extents=part.size)
        elif isinstance(shape, Sphere):
            part = RenderPart(name, X_WG, primitive="sphere", size=(shape.radius(),), rgba=rgba)
            m = trimesh.creation.icosphere(subdivisions=4, radius=shape.radius())
        elif isinstance(shape, Cylinder):
            part = RenderPart(name, X_WG, primitive="cylinder",
                              size=(shape.radius(), shape.length()), rgba=rgba)
            m = trimesh.creation.cylinder(radius=shape.radius(), height=shape.length(),
                                          sections=64)
        else:
            raise SceneError(f"{path}: visual geometry '{name}' is a {type(shape).__name__}, "
                             "which gainfield does not support (use Mesh, Box, Sphere, "
                             "Cylinder)")
        m.apply_transform(X_WG)
        parts.append(part)
        meshes.append(m)
    if not meshes:
        raise SceneError(f"{path}: the model has no visual geometry (empty geometry)")
    return parts, trimesh.util.concatenate(meshes)


class Scene:
    """A loaded scene.  Build with :func:`load_scene`."""

    def __init__(self, config: SceneConfig, source: Path, parts: list[RenderPart],
                 mesh: trimesh.Trimesh):
        self.config = config
        self.source = source
        self.parts = parts
        self._mesh = mesh
        self.where = source   # how errors name the scene (its file, with its overrides)
        self._proximity = None
        self._raycaster = None
        self._bodies = None

    # -- basic properties -------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.config.name

    def camera_model(self) -> CameraModel:
        c = self.config.camera
        return CameraModel(c.width, c.height, math.radians(c.fov_y_deg))

    def flight_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        fv = self.config.flight_volume
        return np.array(fv.min, float), np.array(fv.max, float)

    def evaluation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        eb = self.config.evaluation_box
        return np.array(eb.min, float), np.array(eb.max, float)

    def start_pose(self) -> tuple[np.ndarray, float]:
        """(p_WB, yaw) of the vehicle's start."""
        return np.array(self.config.start.position, float), math.radians(self.config.start.yaw_deg)

    # -- ground truth -------------------------------------------------------------------
    def ground_truth_mesh(self, crop: bool = False) -> trimesh.Trimesh:
        """The rendered surfaces as one mesh in W (cropped to the closed evaluation box on
        request: faces lying in a box face, as a room's walls do, are kept)."""
        if not crop:
            return self._mesh
        from gainfield.metrics import surface_in_box

        lo, hi = self.evaluation_bounds()
        cut = surface_in_box(self._mesh.vertices, self._mesh.faces, lo, hi)
        mesh = trimesh.Trimesh(cut.vertices.copy(), cut.faces, process=False)  # never a view of ours
        mesh.remove_unreferenced_vertices()
        return mesh

    def sample_surface(self, count: int = 300_000, seed: int = 0, crop: bool = True) -> np.ndarray:
        """Seeded uniform samples (count, 3) on the (cropped) ground-truth surface."""
        mesh = self.ground_truth_mesh(crop=crop)
        points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
        return np.asarray(points)

    def distance_to_surface(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance (N,) from points in W to the ground-truth surface."""
        if self._proximity is None:
            self._proximity = trimesh.proximity.ProximityQuery(self._mesh)
        _, dist, _ = self._proximity.on_surface(np.atleast_2d(np.asarray(points, float)))
        return dist

    def _raycasting_scene(self):
        """Open3D's RaycastingScene (Embree) over the ground truth, built once."""
        if self._raycaster is None:
            import open3d as o3d

            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(o3d.core.Tensor(np.asarray(self._mesh.vertices, np.float32)),
                             o3d.core.Tensor(np.asarray(self._mesh.faces, np.uint32)))
            self._raycaster = rc
        return self._raycaster

    @property
    def collision_radius(self) -> float:
        """The vehicle's body radius: a surface closer than this to its position is a
        collision (half ``vehicle_clearance``, which the start and load checks keep)."""
        return 0.5 * float(self.config.vehicle_clearance)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance (N,) from points to the ground truth on an accelerated query
        (Open3D's RaycastingScene: ~1 us a point on 8k triangles, 500x trimesh's), in
        float32 (errors ~1e-7 of the coordinates).  For the collision monitor and load-time
        checks; the evaluation uses the exact :meth:`distance_to_surface`."""
        import open3d as o3d

        pts = np.atleast_2d(np.asarray(points, np.float32))
        return self._raycasting_scene().compute_distance(o3d.core.Tensor(pts)).numpy().astype(float)

    def enclosure(self, point: np.ndarray, rays: int = 256) -> float:
        """The share of ``rays`` directions (evenly spread on the sphere) in which a ray from
        ``point`` hits the geometry: 1 inside a closed object or a room."""
        import open3d as o3d

        i = np.arange(rays) + 0.5
        z = 1.0 - 2.0 * i / rays
        a = math.pi * (3.0 - math.sqrt(5.0)) * i
        r = np.sqrt(1.0 - z * z)
        d = np.stack([r * np.cos(a), r * np.sin(a), z], axis=1)
        origins = np.repeat(np.asarray(point, float)[None], rays, axis=0)
        t = self._raycasting_scene().cast_rays(o3d.core.Tensor(
            np.hstack([origins, d]).astype(np.float32)))["t_hit"].numpy()
        return float(np.mean(np.isfinite(t)))

    def is_inside_geometry(self, points: np.ndarray) -> np.ndarray:
        """True for points inside a closed part of the geometry or within the clearance.

        The shipped meshes are not watertight (walls are open sheets), so 'inside' is
        judged by distance: a point closer than the vehicle clearance to any surface counts
        as in collision.  Points below the lowest surface are also inside.
        """
        pts = np.atleast_2d(np.asarray(points, float))
        inside = self.clearance(pts) < self.config.vehicle_clearance
        for body in self._closed_bodies():
            inside |= body.contains(pts)
        return inside

    def _closed_bodies(self) -> list:
        """The watertight connected parts of the mesh (solids one can be inside of)."""
        if self._bodies is None:
            merged = self._mesh.copy()
            merged.merge_vertices()
            # Outward-facing closed shells only: a room's inward box encloses free space.
            self._bodies = [b for b in merged.split(only_watertight=True) if b.volume > 0]
        return self._bodies

    # -- held-out views ------------------------------------------------------------------
    def heldout_indices(self, split: str) -> list[int]:
        """Indices into the held-out views of a split: ``validation`` (odd indices),
        ``test`` (even) or ``all``.  The halves interleave, so both cover the region alike."""
        n = self.config.heldout.count
        if split == "all":
            return list(range(n))
        if split == "validation":
            return list(range(1, n, 2))
        if split == "test":
            return list(range(0, n, 2))
        raise SceneError(f"held-out split must be 'validation', 'test' or 'all', got '{split}'")

    def heldout_views(self, split: str) -> list[np.ndarray]:
        """X_WC (4 x 4) of the held-out views of ``split`` (see :meth:`heldout_indices`).

        Tune on ``validation``; ``test`` is for the final evaluation
        (:mod:`gainfield.evaluation`) alone, and a test of the suite checks that nothing
        else asks for it."""
        views = self._heldout_views()
        return [views[i] for i in self.heldout_indices(split)]

    def _heldout_views(self) -> list[np.ndarray]:
        h = self.config.heldout
        center = np.array(self.config.scene_center, float)
        if h.count <= 0:
            raise SceneError(f"{self.source}: heldout.count must be positive, got {h.count}")
        if h.kind == "hemisphere":
            return hemisphere_views(center, h.radius, h.count, math.radians(h.min_elevation_deg))
        if h.kind == "free_space":
            return self._free_space_views()
        raise SceneError(f"{self.source}: heldout.kind must be 'hemisphere' or 'free_space', "
                         f"got '{h.kind}'")

    def _free_space_views(self) -> list[np.ndarray]:
        h = self.config.heldout
        rng = np.random.default_rng(h.seed)
        lo, hi = self.flight_bounds()
        views: list[np.ndarray] = []
        for _ in range(200):  # bounded: 200 rounds of 4 x count candidates
            cand = rng.uniform(lo, hi, size=(4 * h.count, 3))
            ok = self.distance_to_surface(cand) >= h.clearance
            for p in cand[ok]:
                yaw = rng.uniform(-math.pi, math.pi)
                pitch = rng.uniform(-1, 1) * math.radians(h.max_pitch_deg)
                views.append(view_pose(p, yaw, pitch))
                if len(views) == h.count:
                    return views
        raise SceneError(f"{self.source}: found only {len(views)} of {h.count} held-out views "
                         f"at least {h.clearance} m from every surface in the flight volume")


def hemisphere_views(center, radius: float, count: int, min_elevation: float = 0.0):
    """``count`` views evenly spread (Fibonacci) on the upper hemisphere, looking at center."""
    golden = math.pi * (3.0 - math.sqrt(5.0))
    s_lo = math.sin(min_elevation)
    views = []
    for i in range(count):
        s = s_lo + (1.0 - s_lo) * (i + 0.5) / count  # uniform in sin(elevation): equal area
        elevation = math.asin(s)
        azimuth = golden * i
        d = np.array([math.cos(elevation) * math.cos(azimuth),
                      math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])
        p = np.asarray(center, float) + radius * d
        yaw, pitch = look_at(p, center)
        views.append(view_pose(p, yaw, pitch))
    return views


def crop_mesh(mesh: trimesh.Trimesh, lo: np.ndarray, hi: np.ndarray) -> trimesh.Trimesh:
    """The part of ``mesh`` inside the box [lo, hi] (triangles are cut at the box faces) by
    trimesh's plane slicing, which drops faces lying in a box face. The evaluation and
    :meth:`Scene.ground_truth_mesh` cut with :func:`gainfield.metrics.surface_in_box`, which
    keeps them and is ~15x faster; this stays as the reference its tests compare against."""
    out = mesh
    for axis in range(3):
        for sign, bound in ((1.0, lo[axis]), (-1.0, hi[axis])):
            normal = np.zeros(3)
            normal[axis] = sign
            origin = np.zeros(3)
            origin[axis] = bound
            if len(out.faces) == 0:
                return out
            out = trimesh.intersections.slice_mesh_plane(out, normal, origin)
    return out


def _resolve(path_or_name: str | os.PathLike) -> Path:
    s = str(path_or_name)
    if s in SHIPPED_SCENES:
        return SHIPPED_DIR / s / f"{s}.yaml"
    p = Path(s).expanduser()
    if not p.exists():
        raise SceneError(f"{p}: no such file (expected a scene name {list(SHIPPED_SCENES)}, a "
                         f"scene YAML, a mesh {list(MESH_FORMATS)} or a Drake model "
                         f"{list(MODEL_FORMATS)})")
    return p.resolve()


def load_scene_config(yaml_path: Path, overrides: str | os.PathLike | None = None,
                      defaults: SceneConfig | None = None) -> SceneConfig:
    from gainfield.config_io import ConfigError, load_typed

    config = defaults if defaults is not None else SceneConfig()
    for f in [yaml_path, overrides]:
        if f is None:
            continue
        try:
            config = load_typed(SceneConfig, f, defaults=config)
        except ConfigError as e:
            raise SceneError(str(e)) from e
    return config


def load_scene(path_or_name: str | os.PathLike, overrides: str | os.PathLike | None = None,
               check_start: bool = True, up_axis: str | None = None) -> Scene:
    """Loads a shipped scene, a scene YAML, a mesh or a Drake model (see the module doc).

    ``overrides`` is an optional YAML file whose fields replace those of the scene's own
    description (for a bare mesh, it is the description); ``up_axis`` ("z" or "y"), when
    given, replaces the description's.  Errors are ``SceneError``s that name the file and
    the problem.
    """
    path = _resolve(path_or_name)
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        config = load_scene_config(path, overrides)
        if not config.geometry:
            raise SceneError(f"{path}: field 'geometry' is empty; expected a mesh or model file")
        geometry = (path.parent / config.geometry).resolve()
        if not geometry.exists():
            raise SceneError(f"{path}: geometry file '{config.geometry}' not found "
                             f"(looked for {geometry})")
    elif suffix in MESH_FORMATS + MODEL_FORMATS:
        geometry = path
        axis = up_axis or (load_scene_config(Path(overrides), None).up_axis if overrides else "z")
        config = _default_config_for(path, axis if axis in ("y", "z") else "z")
        if overrides is not None:
            config = load_scene_config(Path(overrides), None, defaults=config)
    else:
        raise SceneError(f"{path}: unknown scene format '{suffix}'; expected .yaml, "
                         f"{', '.join(MESH_FORMATS + MODEL_FORMATS)}")
    if not config.name:
        config.name = geometry.stem
    if up_axis:
        config.up_axis = up_axis
    gsuffix = geometry.suffix.lower()
    if config.up_axis not in ("z", "y"):
        raise SceneError(f"{overrides or path}: up_axis must be 'z' or 'y', got '{config.up_axis}'")
    if config.up_axis == "y" and gsuffix not in (".obj", ".ply", ".stl"):
        raise SceneError(f"{overrides or path}: up_axis 'y' applies to .obj, .ply and .stl files; "
                         f"{geometry.name} is {gsuffix} (glTF is y-up by its spec and always "
                         f"turned z-up; a Drake model places its own frames)")
    if gsuffix in MESH_FORMATS:
        mesh = _load_trimesh(geometry, config.up_axis)
        _check_up_axis(mesh, geometry, config.up_axis)
        render_path = convert_for_renderer(geometry)
        missing = _missing_material(geometry)
        if missing is not None:
            import warnings

            warnings.warn(f"{geometry}: its material library '{missing}' is missing; drawn in "
                          f"geometry_color {config.geometry_color} instead", SceneWarning,
                          stacklevel=2)
        own = _has_own_material(render_path) and missing is None
        rgba = None if own else tuple(config.geometry_color)
        X_WG = np.eye(4)
        if config.up_axis == "y":
            X_WG[:3, :3] = R_GLTF
        parts = [RenderPart(config.name, X_WG, mesh_path=render_path, rgba=rgba)]
    elif gsuffix in MODEL_FORMATS:
        parts, mesh = _parts_from_drake_model(geometry)
    else:
        raise SceneError(f"{geometry}: unknown geometry format '{gsuffix}'; expected "
                         f"{', '.join(MESH_FORMATS + MODEL_FORMATS)}")
    scene = Scene(config, geometry, parts, mesh)
    where = f"{path} (with overrides {overrides})" if overrides is not None else path
    _validate(scene, where)
    scene.where = where
    if check_start:
        _check_start(scene, where)
    return scene


# Bytes per voxel of the coarse TSDF (float32 tsdf and weight, uint16 count) plus the
# planner's temporaries over it; measured peaks stay below this.
COARSE_BYTES_PER_VOXEL = 12
MEMORY_SHARE = 0.5   # the coarse map may take at most this share of the machine's memory


def coarse_voxel_count(config: SceneConfig) -> float:
    """Voxels of the coarse TSDF: the flight volume and evaluation box, padded by a voxel,
    at ``planning.l_res``."""
    lo = np.minimum(config.flight_volume.min, config.evaluation_box.min) - config.planning.l_res
    hi = np.maximum(config.flight_volume.max, config.evaluation_box.max) + config.planning.l_res
    return float(np.prod(np.ceil((hi - lo) / config.planning.l_res)))


def _machine_memory() -> int:
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 16 << 30


def check_map_memory(scene: Scene) -> None:
    """Refuses a scene whose coarse map would not fit in memory (a 1 mm mesh gets voxels of
    33 microns and would ask for TiB), naming the figure and the knobs.  Called before a
    mission builds its map (rendering a scene needs no map, so loading does not check)."""
    where = scene.where
    c = scene.config
    if not c.planning.l_res > 0:
        raise SceneError(f"{where}: planning.l_res must be positive, got {c.planning.l_res}")
    need = coarse_voxel_count(c) * COARSE_BYTES_PER_VOXEL
    have = _machine_memory()
    if need > MEMORY_SHARE * have:
        raise SceneError(f"{where}: the coarse map would need {need / 2**30:.3g} GiB "
                         f"({coarse_voxel_count(c):.3g} voxels of {c.planning.l_res:.3g} m over the "
                         f"flight volume and evaluation box), more than {MEMORY_SHARE:.0%} of this "
                         f"machine's {have / 2**30:.3g} GiB; raise planning.l_res or shrink "
                         f"flight_volume (is the mesh in the right unit? its extent is "
                         f"{np.ptp(scene.ground_truth_mesh().vertices, axis=0).round(6).tolist()} m)")


def _check_start(scene: Scene, where) -> None:
    """The start must be clear of the geometry, and in an object scene not enclosed by it
    (the shipped meshes are open sheets, so a start inside the cabin is found by casting
    rays: from inside, every direction hits a surface)."""
    c = scene.config
    p_start, _ = scene.start_pose()
    d = float(scene.clearance(p_start[None])[0])
    shown = [float(v) for v in p_start]
    if scene.is_inside_geometry(p_start[None])[0]:
        raise SceneError(f"{where}: start position {shown} is inside the geometry "
                         f"({d:.3f} m from a surface, vehicle clearance {c.vehicle_clearance} m)")
    if c.kind == "object":
        enclosed = scene.enclosure(p_start)
        if enclosed >= ENCLOSED_FRACTION:
            raise SceneError(f"{where}: start position {shown} is enclosed by the geometry "
                             f"({100 * enclosed:.0f}% of the rays cast from it hit a surface): it is "
                             f"inside a closed object of this '{c.kind}' scene; move start.position "
                             f"outside (or set kind: indoor to fly inside)")


ENCLOSED_FRACTION = 0.98   # share of rays from a point that hit a surface: inside an object


def _validate(scene: Scene, path: Path) -> None:
    c = scene.config
    for field, box in (("flight_volume", c.flight_volume), ("evaluation_box", c.evaluation_box)):
        if len(box.min) != 3 or len(box.max) != 3:
            raise SceneError(f"{path}: {field} needs 3 values in min and max")
        if not np.all(np.array(box.max) > np.array(box.min)):
            raise SceneError(f"{path}: {field}.max {box.max} must exceed min {box.min}")
    if c.kind not in ("object", "indoor"):
        raise SceneError(f"{path}: kind must be 'object' or 'indoor', got '{c.kind}'")
    lo, hi = scene.flight_bounds()
    p, _ = scene.start_pose()
    if len(c.start.position) != 3 or np.any(p < lo) or np.any(p > hi):
        raise SceneError(f"{path}: start.position {c.start.position} is outside the flight "
                         f"volume {list(lo)}..{list(hi)}")
    if c.camera.width <= 0 or c.camera.height <= 0:
        raise SceneError(f"{path}: camera width/height must be positive")
    if not 0 < c.planning.d_n < c.planning.d_f:
        raise SceneError(f"{path}: planning needs 0 < d_n < d_f, got {c.planning.d_n}, "
                         f"{c.planning.d_f}")


def _default_config_for(geometry: Path, up_axis: str = "z") -> SceneConfig:
    """A description for a bare mesh: volumes from its bounding box, object-scene defaults.

    The evaluation box is the mesh's bounds; the flight volume pads them by the largest
    extent; the camera starts on +x looking at the centre; planning parameters scale with
    the object's size like the cabin's do with its 3 m.
    """
    if geometry.suffix.lower() in MODEL_FORMATS:
        _, mesh = _parts_from_drake_model(geometry)
    else:
        mesh = _load_trimesh(geometry, up_axis)
    lo, hi = mesh.bounds
    center = 0.5 * (lo + hi)
    size = float(np.max(hi - lo))
    s = max(size / 3.0, 1e-3)
    c = SceneConfig(name=geometry.stem, kind="object", up_axis=up_axis)
    pad = max(size, 1.0)
    c.flight_volume.min = [float(lo[0] - pad), float(lo[1] - pad), float(max(lo[2], center[2] - pad))]
    c.flight_volume.max = [float(hi[0] + pad), float(hi[1] + pad), float(hi[2] + pad)]
    c.evaluation_box.min = [float(v) for v in lo - 0.01 * s]
    c.evaluation_box.max = [float(v) for v in hi + 0.01 * s]
    c.scene_center = [float(v) for v in center]
    start = center + np.array([0.5 * (hi[0] - lo[0]) + 0.8 * pad, 0.0, 0.0])
    c.start.position = [float(v) for v in start]
    c.start.yaw_deg = 180.0
    p = c.planning
    p.l_s, p.l_res, p.l_step, p.d_n, p.d_f = 3.0 * s, 0.1 * s, 0.2 * s, 0.5 * s, 6.0 * s
    p.d_min, p.d_max, p.l_view, p.goal_tolerance = 2.5 * s, 4.5 * s, 2.0 * s, 0.5 * s
    p.truncation, p.inflation = 0.5 * s, 0.6 * s
    c.heldout.radius = float(0.5 * size + 0.5 * pad)
    c.camera.depth_max = float(max(10.0, 4 * size))
    c.lights = []
    c.completion_threshold = 0.01 * s
    c.vehicle_clearance = 0.1 * s
    return c
