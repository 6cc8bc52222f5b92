"""TSDF figures on the cabin: integration per 400 x 400 frame at 0.1 m and 2 cm over the
flight volume, ray-cast view cost per view (500 rays), surface metrics for 300k points,
with memory, and Open3D's UniformTSDFVolume integrating the same frames at 0.1 m beside
ours (compiled with numba; the numpy version it replaced took 15.2 ms a frame).

    python benchmarks/tsdf_benchmark.py [--frames 20] [--skip-fine]

Goals on 2 cores: <= 5 ms per frame at 0.1 m; <= 3 ms per view cost; metrics < 1 s.
"""

import argparse
import math
import resource
import time

import numpy as np

from gainfield.camera import look_at, view_pose
from gainfield.metrics import mesh_metrics
from gainfield.rendering import GroundTruthRenderer
from gainfield.scene import load_scene
from gainfield.tsdf import TsdfVolume


def frames(scene, n):
    r = GroundTruthRenderer(scene)
    c = np.array(scene.config.scene_center)
    out = []
    for k in range(n):
        a = 2 * math.pi * k / n
        p = c + np.array([3.6 * math.cos(a), 3.6 * math.sin(a), 0.3 + 0.8 * (k % 2)])
        X = view_pose(p, *look_at(p, c))
        out.append((r.render(X)[1], X))
    return out


def bench_integration(scene, data, voxel, label):
    lo, hi = scene.flight_bounds()
    p = scene.config.planning
    vol = TsdfVolume(lo - [0, 0, 0.5], hi, voxel, truncation=max(p.truncation * voxel / 0.1, 3 * voxel),
                     d_near=p.d_n, d_far=p.d_f)
    cam = scene.camera_model()
    vol.integrate(data[0][0], cam, data[0][1])  # warm-up
    times = []
    for depth, X in data:
        t = time.perf_counter()
        vol.integrate(depth, cam, X)
        times.append(time.perf_counter() - t)
    print(f"integration {label:>6s}: {1000 * np.median(times):8.1f} ms/frame (median of {len(times)}), "
          f"{int(np.prod(vol.dims)):,} voxels, {vol.nbytes() / 2**20:.1f} MiB")
    vol.median_ms = 1000 * float(np.median(times))
    return vol


def bench_big_mesh_scoring(scene, min_faces: int = 1_500_000):
    """Scoring a mesh the size of a mission's reconstruction (the NeRF's fused mesh of the
    cabin: ~1.8M faces): the ground truth subdivided until it has ``min_faces``; the cut to
    the evaluation box (compiled, only the boundary faces clipped) against trimesh's plane
    slicing of the whole mesh that it replaced."""
    from gainfield.metrics import SurfaceEvaluator, evaluation_margin, surface_in_box
    from gainfield.scene import crop_mesh

    mesh = scene.ground_truth_mesh()
    while len(mesh.faces) < min_faces:
        mesh = mesh.subdivide()
    ev = SurfaceEvaluator(scene)
    ev.score(mesh)
    t = time.perf_counter()
    m = ev.score(mesh)
    score_s = time.perf_counter() - t
    lo, hi = scene.evaluation_bounds()
    margin = evaluation_margin(lo, hi)
    t = time.perf_counter()
    cut = surface_in_box(mesh.vertices, mesh.faces, lo - margin, hi + margin)
    surface_in_box(cut.vertices, cut.faces, lo, hi)
    ours_s = time.perf_counter() - t
    t = time.perf_counter()
    old = crop_mesh(mesh, lo - margin, hi + margin)
    crop_mesh(old, lo, hi).area
    old_s = time.perf_counter() - t
    print(f"scoring a {len(mesh.faces) / 1e6:.2f}M-face mesh: {score_s:8.2f} s (Acc {100 * m.accuracy:.2f} cm); "
          f"its two box cuts {ours_s:.2f} s, trimesh's plane slicing {old_s:.2f} s "
          f"(areas {cut.area:.3f} / {old.area:.3f} m^2)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--skip-fine", action="store_true")
    args = parser.parse_args()
    scene = load_scene("cabin")
    data = frames(scene, args.frames)
    vol = bench_integration(scene, data, 0.1, "0.1 m")
    ours_ms = vol.median_ms
    if not args.skip_fine:
        bench_integration(scene, data[: max(3, args.frames // 4)], 0.02, "2 cm")
    cam = scene.camera_model()
    rays = vol.view_rays(cam, 500)
    X = data[0][1]
    vol.view_cost(X, rays)
    t = time.perf_counter()
    for _ in range(50):
        vol.view_cost(X, rays)
    print(f"view cost (500 rays):  {1000 * (time.perf_counter() - t) / 50:8.2f} ms/view")
    mesh = scene.ground_truth_mesh()
    mesh_metrics(mesh, scene, count=1000)
    t = time.perf_counter()
    m = mesh_metrics(mesh, scene, count=300_000)
    print(f"surface metrics 300k:  {time.perf_counter() - t:8.2f} s (incl. sampling both surfaces)"
          f"; accuracy {100 * m.accuracy:.2f} cm (ground truth against itself)")
    bench_big_mesh_scoring(scene)
    print(f"peak memory (RSS):     {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:8.0f} MiB")
    import open3d as o3d
    lo, _ = scene.flight_bounds()
    intr = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.focal, cam.focal, cam.cx, cam.cy)
    o3 = o3d.pipelines.integration.UniformTSDFVolume(length=10.0, resolution=100, sdf_trunc=0.5,
                                                     color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor)
    times = []
    for depth, X in data:
        d = np.where(np.isfinite(depth), depth, 0).astype(np.float32)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.zeros((cam.height, cam.width, 3), np.uint8)), o3d.geometry.Image(d),
            depth_scale=1.0, depth_trunc=6.0, convert_rgb_to_intensity=False)
        T = np.linalg.inv(X)
        t = time.perf_counter()
        o3.integrate(rgbd, intr, T)
        times.append(time.perf_counter() - t)
    print(f"integration 0.1 m side by side: gainfield {ours_ms:.1f} ms/frame, Open3D "
          f"{1000 * np.median(times):.1f} ms/frame (goal for ours: <= 5 ms)")


if __name__ == "__main__":
    main()
