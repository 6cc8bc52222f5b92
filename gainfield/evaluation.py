"""The evaluation protocol: the only reader of a scene's test views.

What a mission reports, and how (every figure with its spread and its count):

- **Views.**  A scene's held-out views are split once, independently of any mission seed,
  into validation (odd indices: for every benchmark, sweep and tuned default) and test
  (even indices: read here alone; ``tests/test_evaluation.py`` checks that no other module
  asks for them).  The cabin's and alexander's 200 hemisphere views give 100 test views,
  the childroom's 200 free-space views likewise.
- **Images** at the test views, full resolution, rendered by the model under test beside
  the ground truth: PSNR over the full image, SSIM (scikit-image), depth L1 over pixels
  with a true return, each as mean, standard deviation, count and standard error of the
  mean.  LPIPS is not reported: every packaged LPIPS loads its backbone's weights from a
  model hub at first use, which this project's machines cannot reach.
- **Surfaces** under the crop rule of :mod:`gainfield.metrics` (what is scored is cropped,
  what it is scored against is not), at equal point density, Completion over the
  *observable* ground truth (what some reachable camera position can see), beside the
  ceiling (the ground truth scored against a second sample of itself) and the figures over
  the whole surface in the box (``whole_surface``).
- **Seen fraction**: the share of the observable ground-truth surface in the evaluation box
  that at least one keyframe observed (projects into it and agrees with its sensed depth).
  A surface no keyframe saw cannot be reconstructed by any model: that part of a
  completion gap is the planner's.
- **Uncertainty against error**: over the test views, the Spearman rank correlation
  between a view's mean predicted colour variance and its actual squared colour error
  (the planner's gain lives on the first predicting the second).
- **Fine-TSDF reference** (:mod:`gainfield.fine_tsdf`): the same keyframes fused at the
  scene's fine voxel, meshed, scored by the same surface protocol and rendered at the same
  test views: what a classical fusion of the captured data gives.

The per-step quality curve of a mission uses :class:`Evaluation` with a fixed, evenly
spread subset of the test views (``subset``) and the same surface sampling, so its points
are estimates of the final figures with a stated standard error.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gainfield.metrics import SurfaceEvaluator, depth_l1, mesh_area, psnr, ssim

TEST_SPLIT = "test"


def summary(values) -> dict:
    """Mean, standard deviation (ddof 1), count and standard error of finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    n = len(v)
    if n == 0:
        return {"mean": float("nan"), "std": float("nan"), "count": 0, "sem": float("nan")}
    std = float(v.std(ddof=1)) if n > 1 else 0.0
    return {"mean": float(v.mean()), "std": std, "count": n,
            "sem": std / math.sqrt(n) if n > 1 else float("nan"),
            "min": float(v.min()), "max": float(v.max())}


def t_interval(values) -> tuple[float, float]:
    """Mean and half-width of the 95% Student-t interval of the finite values (over
    seeds); the half-width is nan with fewer than 2 values, both are nan with none."""
    from scipy.stats import t

    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if len(v) == 0:
        return float("nan"), float("nan")
    if len(v) == 1:
        return float(v[0]), float("nan")
    return float(v.mean()), float(t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))


def evenly_spaced(n_total: int, k: int) -> list[int]:
    """k positions spread evenly over range(n_total) (all of them when k >= n_total)."""
    if k <= 0 or k >= n_total:
        return list(range(n_total))
    return sorted(set(np.linspace(0, n_total - 1, k).round().astype(int).tolist()))


def seen_fraction(points: np.ndarray, keyframes, threshold: float) -> float:
    """Share of ``points`` (on the true surface) that some keyframe observed: the point
    projects inside the image in front of the camera, and the sensed depth at its pixel
    agrees with its own depth within 2 x threshold + 2 pixel footprints."""
    pts = np.asarray(points, float)
    if len(pts) == 0:
        return float("nan")
    seen = np.zeros(len(pts), bool)
    for kf in keyframes:
        cam = kf.camera()
        X = kf.X_WC
        p_C = (pts - X[:3, 3]) @ X[:3, :3]
        z = p_C[:, 2]
        front = z > 1e-6
        uv = np.full((len(pts), 2), -1.0)
        uv[front] = cam.project(p_C[front])
        u = np.round(uv[:, 0]).astype(int)
        v = np.round(uv[:, 1]).astype(int)
        ok = front & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height) & ~seen
        if not ok.any():
            continue
        d = kf.depth[v[ok], u[ok]]
        tol = 2.0 * threshold + 2.0 * z[ok] / cam.focal
        hit = np.isfinite(d) & (d > 0) & (np.abs(d - z[ok]) <= tol)
        idx = np.flatnonzero(ok)
        seen[idx[hit]] = True
    return float(seen.mean())


def spearman(a, b) -> float:
    from scipy.stats import spearmanr

    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.ptp(a[ok]) == 0 or np.ptp(b[ok]) == 0:
        return float("nan")
    return float(spearmanr(a[ok], b[ok]).statistic)


class Evaluation:
    """The test-view ground truth of a scene (images rendered once) and its surface
    evaluator; scores any model that renders views and any mesh.

    ``split``: the test views (the final evaluation, the default) or the validation views
    (every sweep and tuned default: benchmarks must pass ``split="validation"``).
    ``subset``: use only that many evenly spread views (the per-step curve).
    ``pixels``: score that many seeded random pixels of each view (the same for every
    view and every call) instead of the whole image: PSNR and depth L1 of those pixels
    are unbiased estimates of the full images' (to within the log), SSIM is not computed.
    """

    def __init__(self, scene, camera, points: int = 300_000, subset: int = 0,
                 surface: SurfaceEvaluator | None = None, pixels: int = 0, split: str = TEST_SPLIT):
        from gainfield.rendering import GroundTruthRenderer

        if split not in (TEST_SPLIT, "validation"):
            raise ValueError(f"Evaluation split must be '{TEST_SPLIT}' or 'validation', got '{split}'")
        self.scene = scene
        self.camera = camera
        self.split = split
        ids = scene.heldout_indices(split)
        views = scene.heldout_views(split)
        keep = evenly_spaced(len(views), subset)
        self.view_ids = [ids[k] for k in keep]
        self.views = [views[k] for k in keep]
        renderer = GroundTruthRenderer(scene, camera)
        self.truth = [renderer.render(X) for X in self.views]
        self.pixels = None
        if 0 < pixels < camera.width * camera.height:
            rng = np.random.default_rng(0)
            flat_ids = np.sort(rng.choice(camera.width * camera.height, pixels, replace=False))
            self.pixels = (flat_ids % camera.width, flat_ids // camera.width)
            v, u = self.pixels[1], self.pixels[0]
            self.truth = [(rgb[v, u], depth[v, u]) for rgb, depth in self.truth]
        self.surface = surface or SurfaceEvaluator(scene, count=points, seed=0)
        self._ceiling = None

    def ceiling(self) -> dict:
        if self._ceiling is None:
            self._ceiling = self.surface.ceiling().as_dict()
        return self._ceiling

    def images(self, render, save_dir: Path | None = None, images_saved: int = 0) -> dict:
        """Scores ``render(X_WC, pixels) -> dict(rgb=uint8, depth[, variance])`` at the test
        views (``pixels`` None: whole H x W images; else (u, v) arrays and flat outputs);
        saves the first ``images_saved`` render-beside-truth PNGs."""
        per_view = []
        for j, (i, X, (rgb, depth)) in enumerate(zip(self.view_ids, self.views, self.truth)):
            out = render(X, self.pixels)
            err2 = np.mean((out["rgb"].astype(np.float64) - rgb.astype(np.float64)) ** 2) / 255.0**2
            row = {"view": int(i), "psnr": psnr(out["rgb"], rgb),
                   "ssim": ssim(out["rgb"], rgb) if self.pixels is None else float("nan"),
                   "depth_l1_cm": 100.0 * depth_l1(out["depth"], depth) if np.isfinite(depth).any()
                   and (depth > 0).any() else float("nan"),
                   "mse": float(err2)}
            if "variance" in out:
                row["predicted_variance"] = float(np.mean(out["variance"]))
            per_view.append(row)
            if save_dir is not None and j < images_saved and self.pixels is None:
                from PIL import Image

                save_dir.mkdir(parents=True, exist_ok=True)
                Image.fromarray(np.concatenate([out["rgb"], rgb], axis=1)).save(
                    save_dir / f"view_{i:03d}_render_vs_truth.png")
        result = {k: summary([r[k] for r in per_view]) for k in ("psnr", "ssim", "depth_l1_cm")}
        if per_view and "predicted_variance" in per_view[0]:
            result["uncertainty_error_spearman"] = spearman(
                [r["predicted_variance"] for r in per_view], [r["mse"] for r in per_view])
        result["per_view"] = per_view
        return result

    def mesh(self, mesh) -> dict:
        """Surface metrics of a mesh (cm), with its triangle count and area."""
        n = int(len(getattr(mesh, "faces", [])))
        sample = self.surface.sample(mesh)
        d = self.surface.score_sample(sample).as_dict()
        d.update({"triangles": n, "area_m2": mesh_area(mesh),
                  "area_in_box_m2": sample.area_in_box})
        error = self.surface.coverage_error(sample)
        if error is not None:
            # An evaluation error, stated, not a number: no Acc / Comp / C.R. to average.
            d.update({"error": error, "accuracy_cm": None, "completion_cm": None,
                      "completion_ratio": None})
        return d

    def seen_fraction(self, keyframes) -> float:
        return seen_fraction(self.surface.ground_truth_points, keyframes, self.surface.threshold)


def flat(images: dict, surface: dict) -> dict:
    """The headline figures as flat keys (psnr, ssim, accuracy_cm, ...) beside the full
    records."""
    return {"psnr": images["psnr"]["mean"], "psnr_std": images["psnr"]["std"],
            "psnr_sem": images["psnr"]["sem"], "ssim": images["ssim"]["mean"],
            "depth_l1_cm": images["depth_l1_cm"]["mean"], "views_evaluated": images["psnr"]["count"],
            "accuracy_cm": surface["accuracy_cm"], "completion_cm": surface["completion_cm"],
            "completion_ratio": surface["completion_ratio"], "threshold_cm": surface["threshold_cm"],
            **({"surface_error": surface["error"]} if "error" in surface else {})}


def nerf_depth_guess(volume, camera, X_WC):
    """The coarse TSDF's ray cast as a lazy depth guess for :meth:`Nerf.render_pixels`
    (asked only where the NeRF's own depth search found no surface)."""
    def guess(u, v):
        return volume.cast_rays(X_WC, camera.pixel_rays(u, v)).depth

    return guess


MESH_RENDER_SCALE = 0.5  # the NeRF renders its fused-depth mesh at half the keyframes' resolution
MESH_DEPTH = "median"   # ... reports each pixel's median depth (Nerf.render's depth) ...
MESH_DEPTH_UPSAMPLE = 4  # ... and fuses it upsampled this much (fine_tsdf.upsample_depth)


def nerf_mesh(nerf, scene, volume, keyframes, method: str = "fused_depth",
              resolution: float = 0.02, render_scale: float = MESH_RENDER_SCALE, colour: bool = True):
    """The NeRF's surface as a mesh.

    ``fused_depth`` (default): the NeRF's own depth and colour rendered at the keyframes'
    poses (at ``render_scale`` of their resolution; the median depth, upsampled
    ``MESH_DEPTH_UPSAMPLE`` times where it is smooth) and fused into a fine TSDF at the
    scene's fine voxel (coarser for coarse images: ``fusion_voxel``; as nerfstudio's ``ns-export tsdf`` does): the surface the field
    renders, without the floaters an iso-surface keeps, and defined indoors, where the
    density that renders the walls may never cross a fixed level.
    ``density``: marching cubes of the density at the level ln 2 / ``resolution``, over the
    evaluation box grown by the sampling margin.
    ``colour=False``: the fused mesh grey, its keyframe renders without the colour branch
    (the same depths, so the same surface and figures, ~15% sooner: the per-step curve).
    """
    from gainfield.metrics import evaluation_margin

    lo, hi = scene.evaluation_bounds()
    if method == "density":
        margin = evaluation_margin(lo, hi)
        return nerf.mesh(lo - margin, hi + margin, resolution)
    if method != "fused_depth":
        raise ValueError(f"nerf mesh method must be 'fused_depth' or 'density', got '{method}'")
    from gainfield.camera import CameraModel
    from gainfield.fine_tsdf import FineTsdf, fusion_voxel, upsample_depth

    if not keyframes:
        import trimesh

        return trimesh.Trimesh()
    margin = evaluation_margin(lo, hi)
    voxel = fusion_voxel(scene, keyframes[0].camera().scaled(render_scale))
    tsdf = FineTsdf(lo, hi, voxel, depth_max=scene.config.camera.depth_max, margin=margin)
    f = MESH_DEPTH_UPSAMPLE
    for kf in keyframes:
        cam = kf.camera().scaled(render_scale)
        out = nerf.render(cam, kf.X_WC, depth_guess=nerf_depth_guess(volume, cam, kf.X_WC), color=colour,
                          depth=MESH_DEPTH)
        rgb = out["rgb"] if colour else np.full_like(out["rgb"], 128)
        fused_cam = CameraModel(cam.width * f, cam.height * f, cam.fov_y)
        tsdf.integrate(rgb.repeat(f, axis=0).repeat(f, axis=1), upsample_depth(out["depth"], f), fused_cam, kf.X_WC)
    return tsdf.mesh()


def evaluate_nerf(ev: Evaluation, nerf, volume, keyframes, mesh_method: str = "fused_depth",
                  mesh_resolution: float = 0.02, out: Path | None = None,
                  images_saved: int = 0, memo: dict | None = None,
                  mesh_colour: bool = True) -> tuple[dict, object]:
    """Images and surface of the online NeRF (query-time depth guesses from the coarse
    TSDF where its own depth search fails, as the planner sees it); (record, mesh).

    ``memo`` (a dict the caller keeps): the mesh and its surface figures are kept there and
    reused by the next call for the same model version, keyframes, map, mesh settings and
    surface samples (the mission's last per-step point and its final evaluation score the
    same mesh: it is extracted and scored once). ``mesh_colour=False``: a grey mesh, the
    same surface figures sooner (:func:`nerf_mesh`)."""
    import time

    cam = ev.camera

    def render(X, pixels):
        guess = nerf_depth_guess(volume, cam, X)
        if pixels is None:
            return nerf.render(cam, X, depth_guess=guess)
        return nerf.render_pixels(cam, X, pixels[0], pixels[1], guess)

    t = time.perf_counter()
    images = ev.images(render, save_dir=(out / "heldout") if out else None, images_saved=images_saved)
    images_s = time.perf_counter() - t
    t = time.perf_counter()
    key = (nerf.version, len(keyframes), getattr(volume, "version", None), mesh_method, mesh_resolution,
           mesh_colour)
    reused = memo is not None and memo.get("key") == key and memo.get("surface_evaluator") is ev.surface
    if reused:
        mesh, surface = memo["mesh"], memo["surface"]
    else:
        mesh = nerf_mesh(nerf, ev.scene, volume, keyframes, mesh_method, mesh_resolution, colour=mesh_colour)
        surface = ev.mesh(mesh)
        if memo is not None:
            memo.clear()
            memo.update(key=key, surface_evaluator=ev.surface, mesh=mesh, surface=surface)
    mesh_s = time.perf_counter() - t
    record = {**flat(images, surface), "images": images, "surface": surface,
              "mesh_method": mesh_method, "wall_images_s": images_s, "wall_mesh_s": mesh_s,
              "mesh_reused": reused}
    if mesh_method == "density":
        record["mesh_resolution_m"] = mesh_resolution
    elif keyframes:
        from gainfield.fine_tsdf import fusion_voxel

        record["mesh_voxel_m"] = fusion_voxel(ev.scene, keyframes[0].camera().scaled(MESH_RENDER_SCALE))
        record.update(mesh_render_scale=MESH_RENDER_SCALE, mesh_depth=MESH_DEPTH,
                      mesh_depth_upsample=MESH_DEPTH_UPSAMPLE)
    if "uncertainty_error_spearman" in images:
        record["uncertainty_error_spearman"] = images["uncertainty_error_spearman"]
    return record, mesh


def evaluate_fine_tsdf(ev: Evaluation, keyframes, voxel: float | None = None, out: Path | None = None,
                       images_saved: int = 0) -> tuple[dict, object]:
    """The fine TSDF of ``keyframes`` (the reference beside a NeRF, or the reconstruction of
    a method without one): fused, meshed, rendered at the test views (the first
    ``images_saved`` saved under ``out/heldout``), scored; (record, mesh)."""
    import time

    from gainfield.fine_tsdf import MeshRenderer, default_fine_voxel, fusion_voxel, fuse_keyframes

    voxel = voxel or (fusion_voxel(ev.scene, keyframes[0].camera()) if keyframes
                      else default_fine_voxel(ev.scene))
    t = time.perf_counter()
    tsdf = fuse_keyframes(ev.scene, keyframes, voxel)
    fuse_s = time.perf_counter() - t
    mesh = tsdf.mesh()
    renderer = MeshRenderer(mesh, ev.camera, ev.scene.config.background_rgb)
    holes, covered = [], []

    def render(X, pixels):
        rgb, depth = renderer.render(X)
        if pixels is not None:
            rgb, depth = rgb[pixels[1], pixels[0]], depth[pixels[1], pixels[0]]
        _, true_depth = ev.truth[len(holes)]
        real = np.isfinite(true_depth) & (true_depth > 0)
        hole = real & ~np.isfinite(depth)
        holes.append(float(hole.sum() / max(1, real.sum())))
        if (~hole).any():
            covered.append(psnr(rgb[~hole], ev.truth[len(holes) - 1][0][~hole]))
        return {"rgb": rgb, "depth": depth}

    images = ev.images(render, save_dir=(out / "heldout") if out else None, images_saved=images_saved)
    surface = ev.mesh(mesh)
    record = {**flat(images, surface), "images": images,
              "surface": surface, "voxel_m": voxel, "frames": tsdf.frames,
              "fuse_ms_per_frame": 1000.0 * fuse_s / max(1, tsdf.frames),
              "memory_mib": tsdf.memory_bytes() / 2**20,
              "hole_fraction": summary(holes), "psnr_without_holes": summary(covered)}
    return record, mesh


def evaluate_reconstruction(ev: Evaluation, nerf, volume, keyframes, mesh_method: str = "fused_depth",
                            mesh_resolution: float = 0.02, out: Path | None = None,
                            images_saved: int = 0, subset_ids=(), fine_tsdf: bool = True,
                            memo: dict | None = None) -> dict:
    """The final evaluation of a mission's reconstruction: the NeRF at the test views and
    its surface (``out/mesh.ply``), the ceiling, the seen fraction of ``keyframes`` and the
    fine-TSDF reference of the same keyframes (``out/fine_tsdf_mesh.ply``), with the wall
    time of each part."""
    import time

    t0 = time.perf_counter()
    if nerf is None:
        # A method without a model (AEP, IPP): its reconstruction is the fine TSDF itself.
        record, mesh = evaluate_fine_tsdf(ev, keyframes, out=out, images_saved=images_saved)
        record["reconstruction"] = "fine_tsdf"
        fine_tsdf = False   # it is the reconstruction, not a reference beside it
    else:
        record, mesh = evaluate_nerf(ev, nerf, volume, keyframes, mesh_method, mesh_resolution, out=out,
                                     images_saved=images_saved, memo=memo)
        record["reconstruction"] = "nerf"
    if out is not None and len(mesh.faces):
        mesh.export(out / "mesh.ply")
    wall = {"reconstruction_s": time.perf_counter() - t0}
    t = time.perf_counter()
    record["ceiling"] = ev.ceiling()
    record["seen_fraction"] = ev.seen_fraction(keyframes)
    wall["ceiling_and_seen_s"] = time.perf_counter() - t
    if subset_ids:
        sub = set(subset_ids)
        vals = [r["psnr"] for r in record["images"]["per_view"] if r["view"] in sub]
        record["psnr_per_step_subset"] = float(np.mean(vals)) if vals else float("nan")
    if fine_tsdf and keyframes:
        t = time.perf_counter()
        try:
            fine, fine_mesh = evaluate_fine_tsdf(ev, keyframes)
            record["fine_tsdf"] = fine
            if out is not None and len(fine_mesh.faces):
                fine_mesh.export(out / "fine_tsdf_mesh.ply")
        except Exception as e:  # noqa: BLE001 - the NeRF's figures stand without it
            record["fine_tsdf"] = {"error": f"{type(e).__name__}: {e}"}
        wall["fine_tsdf_s"] = time.perf_counter() - t
    record["wall_s"] = wall
    return record
