"""A fine, coloured TSDF of captured keyframes (Open3D's ``VoxelBlockGrid``), and a
ray-cast renderer for coloured meshes.

The fine TSDF is what the captured data allows a classical pipeline to reconstruct: the
sensed depth and colour of the mission's keyframes fused at ~1 cm (cabin), 2 cm
(childroom) or 20 cm (alexander), as the paper reconstructs for its volumetric baselines.
The evaluation reports its surface and image scores next to the NeRF's, so a gap can be
told apart into the model's (the NeRF is worse than the fused data) and the views' (the
data itself is missing).  AEP and IPP reconstruct with it as well.

Only what lies within ``margin`` of the box [lo, hi] is fused (depth pixels whose points
fall outside are dropped), which keeps the block hash small: a 10 x 10 m ground at 1 cm
would need gigabytes.

Open3D is imported on first use; it needs the system library ``libusb-1.0`` (Debian:
``apt-get install libusb-1.0-0``), and a missing one is reported as such.
"""

from __future__ import annotations

import numpy as np
import trimesh

from gainfield.camera import CameraModel


class FineTsdfError(RuntimeError):
    """Open3D is missing or cannot be imported (the message says what to install)."""


def _o3d():
    try:
        import open3d as o3d
    except ImportError as e:  # the wheel needs a system library too
        hint = (" (the system library libusb-1.0 is missing: apt-get install libusb-1.0-0)"
                if "libusb" in str(e) else " (pip install open3d-cpu)")
        raise FineTsdfError(f"the fine TSDF needs Open3D: {e}{hint}") from e
    return o3d


class FineTsdf:
    """Coloured TSDF fused from keyframes on a sparse voxel-block grid.

    voxel: voxel size (m); truncation: in voxels (the distance band is
    ``truncation * voxel``); depth_max: depth beyond it is ignored (m).
    """

    def __init__(self, lo, hi, voxel: float, truncation: float = 4.0, depth_max: float = 10.0,
                 margin: float | None = None, block_resolution: int = 8,
                 block_count: int = 50_000):
        if not voxel > 0:
            raise ValueError(f"FineTsdf: voxel must be positive, got {voxel}")
        o3d = _o3d()
        self._o3d = o3d
        self.lo = np.asarray(lo, float)
        self.hi = np.asarray(hi, float)
        self.voxel = float(voxel)
        self.truncation = float(truncation)
        self.depth_max = float(depth_max)
        self.margin = float(truncation * voxel * 2 if margin is None else margin)
        self.device = o3d.core.Device("CPU:0")
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3d.core.float32, o3d.core.float32, o3d.core.float32),
            attr_channels=((1,), (1,), (3,)), voxel_size=self.voxel,
            block_resolution=block_resolution, block_count=block_count, device=self.device)
        self.block_resolution = int(block_resolution)
        self.frames = 0

    def _masked_depth(self, depth: np.ndarray, camera: CameraModel, X_WC: np.ndarray):
        """Depth with 0 where there is no return, too far, or the point is outside the box
        (plus margin)."""
        d = np.asarray(depth, np.float32).copy()
        bad = ~np.isfinite(d) | (d <= 0) | (d > self.depth_max)
        d[bad] = 0.0
        p_C = camera.pixel_rays() * d[..., None]
        p_W = p_C @ X_WC[:3, :3].T + X_WC[:3, 3]
        out = np.any((p_W < self.lo - self.margin) | (p_W > self.hi + self.margin), axis=-1)
        d[out] = 0.0
        return d

    def integrate(self, rgb: np.ndarray, depth: np.ndarray, camera: CameraModel,
                  X_WC: np.ndarray) -> None:
        """Fuses one RGB-D image (rgb uint8 H x W x 3, depth metres, X_WC the camera pose)."""
        o3d = self._o3d
        core = o3d.core
        d = self._masked_depth(depth, camera, np.asarray(X_WC, float))
        if not ((d > 0) & (d <= self.depth_max)).any():
            self.frames += 1   # nothing in range (a view of the sky): nothing to fuse
            return
        depth_t = o3d.t.geometry.Image(core.Tensor(d[..., None], device=self.device))
        color_t = o3d.t.geometry.Image(core.Tensor(
            np.ascontiguousarray(rgb, np.float32) / 255.0, device=self.device))
        K = core.Tensor(np.asarray(camera.K, np.float64))
        T_CW = core.Tensor(np.linalg.inv(np.asarray(X_WC, float)))
        try:
            blocks = self.grid.compute_unique_block_coordinates(
                depth_t, K, T_CW, depth_scale=1.0, depth_max=self.depth_max,
                trunc_voxel_multiplier=self.truncation)
        except RuntimeError as e:
            if "No block is touched" not in str(e):
                raise
            self.frames += 1   # every valid pixel lies outside the volume: nothing to fuse
            return
        self.grid.integrate(blocks, depth_t, color_t, K, K, T_CW, depth_scale=1.0,
                            depth_max=self.depth_max, trunc_voxel_multiplier=self.truncation)
        self.frames += 1

    def integrate_keyframes(self, keyframes) -> None:
        for kf in keyframes:
            self.integrate(kf.rgb, kf.depth, kf.camera(), kf.X_WC)

    def mesh(self, weight_threshold: float = 0.5) -> trimesh.Trimesh:
        """The zero level set as a trimesh with per-vertex colours (uint8 RGBA), over voxels
        whose fused weight exceeds ``weight_threshold`` (0.5: seen at least once; Open3D
        keeps voxels with weight strictly above it)."""
        if self.frames == 0 or self.grid.hashmap().size() == 0:
            return trimesh.Trimesh()
        m = self.grid.extract_triangle_mesh(weight_threshold=weight_threshold).to_legacy()
        v = np.asarray(m.vertices)
        f = np.asarray(m.triangles)
        if len(f) == 0:
            return trimesh.Trimesh()
        c = np.asarray(m.vertex_colors) if m.has_vertex_colors() else np.full((len(v), 3), 0.5)
        rgba = np.concatenate([np.clip(c * 255.0 + 0.5, 0, 255), np.full((len(v), 1), 255)], axis=1)
        # Open3D's block hash map is filled by parallel threads, so the order of vertices and
        # faces varies from run to run; a canonical order (sorted by position) makes the mesh,
        # and the seeded surface samples drawn from it, repeat exactly.
        order = np.lexsort(v.T[::-1])
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        v, rgba, f = v[order], rgba[order], rank[f]
        f = f[np.lexsort(np.sort(f, axis=1).T[::-1])]
        return trimesh.Trimesh(v, f, vertex_colors=rgba.astype(np.uint8), process=False)

    def memory_bytes(self) -> int:
        """Bytes held by the allocated blocks (tsdf, weight and colour: 20 bytes a voxel)."""
        return int(self.grid.hashmap().size()) * self.block_resolution**3 * 20


class MeshRenderer:
    """Renders a mesh with per-vertex colours at camera poses by ray casting (Open3D's
    ``RaycastingScene``, Embree): RGB uint8 (background where rays miss) and z-depth
    (inf where they miss).  Colours are interpolated barycentrically; there is no shading:
    the fused colours already carry the scene's world-fixed lighting."""

    def __init__(self, mesh: trimesh.Trimesh, camera: CameraModel, background=(0.8, 0.9, 1.0)):
        o3d = _o3d()
        self._o3d = o3d
        self.camera = camera
        self.background = np.clip(np.asarray(background, float) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        self.empty = len(mesh.faces) == 0
        if self.empty:
            return
        self.faces = np.asarray(mesh.faces, np.int64)
        colors = getattr(mesh.visual, "vertex_colors", None)
        self.colors = (np.asarray(colors, float)[:, :3] if colors is not None and len(colors)
                       else np.full((len(mesh.vertices), 3), 128.0))
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                                 o3d.core.Tensor(self.faces.astype(np.uint32)))
        self._rays_C = camera.pixel_rays().reshape(-1, 3)

    def render(self, X_WC: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        H, W = self.camera.height, self.camera.width
        rgb = np.broadcast_to(self.background, (H * W, 3)).copy()
        depth = np.full(H * W, np.inf, np.float32)
        if self.empty:
            return rgb.reshape(H, W, 3), depth.reshape(H, W)
        X = np.asarray(X_WC, float)
        d_W = self._rays_C @ X[:3, :3].T  # unit z in the camera: t along it is the z-depth
        o_W = np.broadcast_to(X[:3, 3], d_W.shape)
        rays = self._o3d.core.Tensor(np.concatenate([o_W, d_W], axis=1).astype(np.float32))
        ans = self.scene.cast_rays(rays)
        t = ans["t_hit"].numpy()
        hit = np.isfinite(t)
        prim = ans["primitive_ids"].numpy()[hit].astype(np.int64)
        uv = ans["primitive_uvs"].numpy()[hit]
        tri = self.faces[prim]
        w = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        c = (self.colors[tri] * w[..., None]).sum(axis=1)
        rgb[hit] = np.clip(c + 0.5, 0, 255).astype(np.uint8)
        depth[hit] = t[hit]
        return rgb.reshape(H, W, 3), depth.reshape(H, W)


def _taps(n: int, factor: int):
    """Bilinear taps of an axis of n pixels upsampled by ``factor``: the lower neighbour
    (n * factor,), the upper one and the upper one's weight (pixel centres at integers;
    clamped at the borders)."""
    x = (np.arange(n * factor) - 0.5 * (factor - 1)) / factor
    x = np.clip(x, 0.0, n - 1)
    lo = np.minimum(np.floor(x).astype(np.int64), max(n - 2, 0))
    return lo, np.minimum(lo + 1, n - 1), (x - lo)


def upsample_depth(depth: np.ndarray, factor: int, rel: float = 0.03) -> np.ndarray:
    """A depth image (H, W) at ``factor`` times its resolution (the same field of view:
    ``CameraModel(W * factor, H * factor, fov_y)``): bilinear where the four pixels around
    a new one are finite and span less than ``rel`` of the smallest of them, the nearest pixel's
    depth elsewhere (at a depth edge or a hole: no point is invented between a surface and
    what is behind it).  Fusing it puts each voxel's projection between the rendered rays
    rather than on the nearest one, which a coarse render would otherwise quantise to its
    pixel footprint."""
    d = np.asarray(depth, np.float32)
    if factor == 1:
        return d.copy()
    if factor < 1 or int(factor) != factor:
        raise ValueError(f"upsample_depth: factor must be a positive integer, got {factor}")
    H, W = d.shape
    y0, y1, ty = _taps(H, int(factor))
    x0, x1, tx = _taps(W, int(factor))
    q = [d[np.ix_(y, x)] for y in (y0, y1) for x in (x0, x1)]   # 00, 01, 10, 11
    ty, tx = ty[:, None].astype(np.float32), tx[None, :].astype(np.float32)
    fin = np.isfinite(q[0]) & np.isfinite(q[1]) & np.isfinite(q[2]) & np.isfinite(q[3])
    qz = [np.where(fin, v, 0.0) for v in q]
    lin = ((1 - ty) * ((1 - tx) * qz[0] + tx * qz[1]) + ty * ((1 - tx) * qz[2] + tx * qz[3]))
    lo_ = np.minimum(np.minimum(qz[0], qz[1]), np.minimum(qz[2], qz[3]))
    hi_ = np.maximum(np.maximum(qz[0], qz[1]), np.maximum(qz[2], qz[3]))
    smooth = fin & (hi_ - lo_ <= rel * lo_)
    yn = np.where(ty[:, 0] < 0.5, y0, y1)
    xn = np.where(tx[0] < 0.5, x0, x1)
    return np.where(smooth, lin, d[np.ix_(yn, xn)]).astype(np.float32)


def default_fine_voxel(scene) -> float:
    """The scene's fine-TSDF voxel: its YAML's ``fine_voxel``, else l_res / 10."""
    v = getattr(scene.config, "fine_voxel", 0.0) or 0.0
    return float(v) if v > 0 else scene.config.planning.l_res / 10.0


def fusion_voxel(scene, camera) -> float:
    """The voxel to fuse images of ``camera`` at: the scene's fine voxel, or, for coarse
    images, 0.4 x the pixel footprint at the scene's typical depth d_u = (d_min + d_max) / 2.
    Open3D allocates voxel blocks (8^3 voxels) only where depth points fall, so with pixels
    farther apart than ~2.5 voxels the blocks between them stay empty and the mesh is a
    sparse dot pattern (measured: a tiny mission's 20 x 20 renders at 1 cm gave 1% of the
    cabin's surface).  At full size (400 x 400, half-resolution renders) every shipped
    scene keeps its fine voxel."""
    p = scene.config.planning
    d_u = 0.5 * (p.d_min + p.d_max)
    return max(default_fine_voxel(scene), 0.4 * d_u / camera.focal)


def fuse_keyframes(scene, keyframes, voxel: float | None = None) -> FineTsdf:
    """A fine TSDF of ``keyframes`` around the scene's evaluation box (``voxel`` None: the
    fusion voxel of their camera)."""
    lo, hi = scene.evaluation_bounds()
    voxel = voxel or (fusion_voxel(scene, keyframes[0].camera()) if keyframes else default_fine_voxel(scene))
    margin = 0.1 * float(np.linalg.norm(hi - lo))
    tsdf = FineTsdf(lo, hi, voxel, depth_max=scene.config.camera.depth_max, margin=margin)
    tsdf.integrate_keyframes(keyframes)
    return tsdf
