"""Drake rendering of a scene: VTK on EGL, world-fixed lights, the project's camera.

``register_scene`` puts a :class:`~gainfield.scene.Scene` into a SceneGraph as anchored
geometry with illustration and perception roles; ``make_render_cameras`` turns the
project's :class:`~gainfield.camera.CameraModel` into Drake's render cameras; and
:class:`GroundTruthRenderer` renders RGB and depth for any list of camera poses X_WC
with exactly the renderer and camera the closed loop uses.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import (Box, ClippingRange, ColorRenderCamera, Cylinder,
                              DepthRange, DepthRenderCamera, GeometryInstance,
                              IllustrationProperties, LightParameter, MakeRenderEngineVtk,
                              Mesh, PerceptionProperties, RenderCameraCore, RenderEngineVtkParams,
                              RenderLabel, Rgba, SceneGraph, Sphere)
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo

from gainfield.camera import CameraModel
from gainfield.scene import Scene

RENDERER_NAME = "gainfield_vtk"
RENDER_PRINCIPAL_POINT_SHIFT = 0.5

# Lights for scenes whose YAML names none: three at 120 degrees of azimuth, 25 degrees
# above the horizon, which light every vertical face about equally (0.54 to 0.6 of the
# intensity) and the tops more.  Each light costs ~1.7 ms per 400 x 400 colour frame (no camera headlight: colour must not depend on
# the view for the NeRF).
DEFAULT_LIGHTS = (((-0.785, -0.453, -0.423), 0.6), ((0.785, -0.453, -0.423), 0.6),
                  ((0.0, 0.906, -0.423), 0.6))


def render_engine_params(scene: Scene) -> RenderEngineVtkParams:
    """VTK on EGL (headless), lights fixed in the world frame, the scene's background."""
    lights = [(l.direction, l.intensity) for l in scene.config.lights] or DEFAULT_LIGHTS
    params = RenderEngineVtkParams()
    params.backend = "EGL"
    params.default_clear_color = list(scene.config.background_rgb)
    params.lights = [LightParameter(type="directional", frame="world",
                                    direction=np.asarray(d, float) / np.linalg.norm(d),
                                    intensity=float(i)) for d, i in lights]
    return params


def add_renderer(scene_graph: SceneGraph, scene: Scene) -> None:
    if not scene_graph.HasRenderer(RENDERER_NAME):
        scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(render_engine_params(scene)))


def _shape(part):
    if part.mesh_path is not None:
        return Mesh(str(part.mesh_path), part.scale)
    if part.primitive == "box":
        return Box(*part.size)
    if part.primitive == "sphere":
        return Sphere(part.size[0])
    if part.primitive == "cylinder":
        return Cylinder(*part.size)
    raise ValueError(f"render part '{part.name}' has neither a mesh nor a known primitive")


def register_scene(scene_graph: SceneGraph, scene: Scene, source_name: str = "scene") -> None:
    """Registers the scene's geometry as anchored geometry (illustration + perception)."""
    source_id = scene_graph.RegisterSource(source_name)
    for k, part in enumerate(scene.parts):
        instance = GeometryInstance(RigidTransform(part.X_WG), _shape(part), f"{part.name}_{k}")
        illustration = IllustrationProperties()
        perception = PerceptionProperties()
        perception.AddProperty("label", "id", RenderLabel(k + 1))
        if part.rgba is not None:
            rgba = Rgba(*part.rgba)
            illustration.AddProperty("phong", "diffuse", rgba)
            perception.AddProperty("phong", "diffuse", rgba)
        instance.set_illustration_properties(illustration)
        instance.set_perception_properties(perception)
        scene_graph.RegisterAnchoredGeometry(source_id, instance)


def make_render_cameras(camera: CameraModel, depth_min: float, depth_max: float,
                        renderer_name: str = RENDERER_NAME):
    """(ColorRenderCamera, DepthRenderCamera) with the camera model's intrinsics.

    Depth outside [depth_min, depth_max] comes back as 0 (too close) or +inf (too far).
    """
    # Measured on Drake 1.51's VTK engine: an image rendered with principal point (cx, cy)
    # shows the ray through (u - cx + 0.5, v - cy + 0.5) at pixel (u, v), half a pixel
    # off the pinhole convention of CameraInfo's own docs (pixel centres at integers).
    # Handing VTK the principal point shifted by +0.5 makes the rendered images obey the
    # project's camera model exactly (tests/test_camera.py checks it on a tilted plane).
    info = CameraInfo(camera.width, camera.height, camera.focal, camera.focal,
                      camera.cx + RENDER_PRINCIPAL_POINT_SHIFT,
                      camera.cy + RENDER_PRINCIPAL_POINT_SHIFT)
    near = min(0.05, 0.5 * depth_min)
    far = depth_max * 1.5
    core = RenderCameraCore(renderer_name, info, ClippingRange(near, far), RigidTransform())
    return ColorRenderCamera(core, False), DepthRenderCamera(core, DepthRange(depth_min, depth_max))


class GroundTruthRenderer:
    """Renders ground-truth RGB (uint8, H x W x 3) and depth (float32, H x W) images.

    Uses the same SceneGraph registration, render engine and camera model as the closed
    loop (only the vehicle is absent).  Images are copies, safe to keep.
    """

    def __init__(self, scene: Scene, camera: CameraModel | None = None):
        self.scene = scene
        self.camera = camera or scene.camera_model()
        builder = DiagramBuilder()
        self._scene_graph = builder.AddSystem(SceneGraph())
        add_renderer(self._scene_graph, scene)
        register_scene(self._scene_graph, scene)
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        c = scene.config.camera
        self._color, self._depth = make_render_cameras(self.camera, c.depth_min, c.depth_max)

    def _query(self):
        sg_context = self._scene_graph.GetMyContextFromRoot(self._context)
        return self._scene_graph.get_query_output_port().Eval(sg_context)

    def render(self, X_WC: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rgb, depth) for one camera pose X_WC (4 x 4)."""
        query = self._query()
        X = RigidTransform(np.asarray(X_WC, float))
        world = self._scene_graph.world_frame_id()
        rgba = query.RenderColorImage(self._color, world, X)
        depth = query.RenderDepthImage(self._depth, world, X)
        rgb = np.array(rgba.data[:, :, :3], copy=True)
        d = np.array(depth.data[:, :, 0], dtype=np.float32, copy=True)
        return rgb, d

    def render_many(self, poses) -> tuple[np.ndarray, np.ndarray]:
        """Stacked (N, H, W, 3) RGB and (N, H, W) depth for a list of poses."""
        out = [self.render(X) for X in poses]
        return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])
