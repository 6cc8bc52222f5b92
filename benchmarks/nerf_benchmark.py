"""NeRF on the cabin from a fixed set of 28 keyframes: held-out PSNR and depth L1 against
wall time, ms per training step, ms per uncertainty query.

    python benchmarks/nerf_benchmark.py [--budget 300] [--views 8] [--threads 2]
    python benchmarks/nerf_benchmark.py --iterations 1750 4250 [--final-lr-end 0.1] [--set w_tv=1e-3]
    python benchmarks/nerf_benchmark.py --run RUN --iterations 1900 4400 --surface [--set ...]

The keyframes are rendered by the project around the building (two rings, 14 azimuths);
held-out views are evenly spread validation views of the scene (never its test views); at query time the NeRF samples
around the depth the coarse TSDF (fused from the same keyframes) predicts.  With ``--run RUN`` a fresh model
(the mission's NeRF settings, then ``--set``) trains on a stored mission's keyframes of
any scene instead: a paired screen of a setting that must be built into the model
(resolutions, focus_share), which ``schedule_benchmark.py`` cannot change.  Goals on 2
cores: step <= 60 ms, one view's uncertainty <= 30 ms, PSNR >= 25 dB within 300 s.
"""

import argparse
import math
import time

import numpy as np
import torch

from gainfield.camera import look_at, view_pose
from gainfield.evaluation import evenly_spaced
from gainfield.keyframe import Keyframe
from gainfield.metrics import depth_l1, psnr
from gainfield.nerf import Nerf, config_for_scene, config_overrides, field_box
from gainfield.rendering import GroundTruthRenderer
from gainfield.scene import load_scene
from gainfield.tsdf import TsdfVolume, depth_image


def keyframes_around(scene, renderer, n=28):
    cam = scene.camera_model()
    c = np.array(scene.config.scene_center)
    out = []
    for k in range(n):
        a = 2 * math.pi * (k // 2) / (n // 2) + (k % 2) * math.pi / (n // 2)
        radius, height = (3.6, 0.5) if k % 2 == 0 else (3.3, 1.8)
        p = c + np.array([radius * math.cos(a), radius * math.sin(a), height])
        X = view_pose(p, *look_at(p, c))
        rgb, depth = renderer.render(X)
        out.append(Keyframe(rgb, depth, X, cam.K, float(k), k))
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--budget", type=float, default=300.0, help="training seconds")
    parser.add_argument("--views", type=int, default=16, help="validation views evaluated")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoints", type=float, nargs="+", default=None,
                        help="training seconds at which to evaluate (default 15 30 60 120 300 600 up to --budget)")
    parser.add_argument("--iterations", type=int, nargs="+", default=None,
                        help="evaluate after these iteration counts instead of wall-time checkpoints "
                             "(a comparison of settings that does not depend on the machine's load)")
    parser.add_argument("--final-lr-end", type=float, default=1.0,
                        help="with --iterations: train the last segment with the learning rates "
                             "decaying to this factor of their base (an annealed final training)")
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="NerfConfig overrides, e.g. w_depth=5 resolutions=64,256")
    parser.add_argument("--run", default=None,
                        help="train on this stored mission's keyframes (its scene and NeRF settings) "
                             "instead of the cabin's two rings")
    parser.add_argument("--surface", action="store_true",
                        help="after the last checkpoint, also score the NeRF's fused-depth mesh "
                             "(Acc / Comp / C.R. against the ground truth, as a mission's evaluation)")
    parser.add_argument("--json", default=None, metavar="FILE",
                        help="write the last checkpoint's per-view PSNR and depth L1 (and the surface "
                             "figures) there: two settings' files pair view by view")
    args = parser.parse_args()
    if args.final_lr_end != 1.0 and not args.iterations:
        parser.error("--final-lr-end needs --iterations (it anneals the last iteration segment)")
    torch.set_num_threads(args.threads)
    try:
        overrides = config_overrides(args.set)
    except ValueError as e:
        parser.error(f"--set: {e}")
    if args.run:
        from gainfield.diagrams.evaluate import EvaluateError, load_run

        try:
            s, scene, kfs, _, vol, _ = load_run(args.run)
        except EvaluateError as e:
            parser.error(f"--run: {e}")
        cam = kfs[0].camera()
        renderer = GroundTruthRenderer(scene, cam)
        from gainfield.diagrams.mission import mission_nerf_config

        cfg = mission_nerf_config(s, scene, **{"seed": args.seed, "device": "cpu", **overrides})
    else:
        scene = load_scene("cabin")
        cam = scene.camera_model()
        renderer = GroundTruthRenderer(scene)
        kfs = keyframes_around(scene, renderer)
        p = scene.config.planning
        lo, hi = scene.flight_bounds()
        vol = TsdfVolume(lo - [0, 0, 0.6], hi, p.l_res, p.truncation, p.d_n, p.d_f)
        for kf in kfs:
            vol.integrate(kf.depth, cam, kf.X_WC)
        cfg = config_for_scene(scene, seed=args.seed, **overrides)
    validation = scene.heldout_views("validation")  # never the test views: this tunes defaults
    views = [validation[i] for i in evenly_spaced(len(validation), args.views)]
    gts = [renderer.render(X) for X in views]
    guesses = [depth_image(vol, cam, X) for X in views]

    nerf = Nerf(*field_box(scene), cfg)
    if overrides:
        print("overrides:", overrides)
    for kf in kfs:
        nerf.add_keyframe(kf)
    print(f"{scene.name}{' (' + args.run + ')' if args.run else ''}, {len(kfs)} keyframes, "
          f"{len(views)} validation views, torch threads {args.threads}")
    print(f"{'train s':>8s} {'iters':>6s} {'PSNR dB':>8s} {'+-sem':>6s} {'depth L1 cm':>11s} {'ms/step':>8s}")
    checkpoints = args.checkpoints or [c for c in (15, 30, 60, 120, 300, 600) if c <= args.budget] or [args.budget]
    trained = 0.0
    marks = args.iterations or checkpoints
    for c in marks:
        t0 = time.perf_counter()
        n0 = nerf.iteration
        if args.iterations and c == marks[-1] and args.final_lr_end != 1.0:
            nerf.train(c - nerf.iteration, lr_end=args.final_lr_end)
        while ((nerf.iteration < c and nerf.skipped_steps < c) if args.iterations
               else (trained + (time.perf_counter() - t0) < c)):
            nerf.train_step()
        dt = time.perf_counter() - t0
        trained += dt
        ms = 1000 * dt / max(1, nerf.iteration - n0)
        ps, dl = [], []
        for X, (rgb, depth), g in zip(views, gts, guesses):
            out = nerf.render(cam, X, depth_guess=g)
            ps.append(psnr(out["rgb"], rgb))
            dl.append(depth_l1(out["depth"], depth))
        sem = np.std(ps, ddof=1) / math.sqrt(len(ps)) if len(ps) > 1 else float("nan")
        print(f"{trained:8.0f} {nerf.iteration:6d} {np.mean(ps):8.2f} {sem:6.2f} {100 * np.mean(dl):11.1f} {ms:8.1f}",
              flush=True)
    record = {"overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in overrides.items()},
              "iteration": nerf.iteration, "psnr": [float(x) for x in ps],
              "depth_l1_cm": [100.0 * float(x) for x in dl]}
    if args.surface:
        from gainfield.evaluation import nerf_mesh
        from gainfield.metrics import SurfaceEvaluator

        t = time.perf_counter()
        surface = SurfaceEvaluator(scene, count=300_000, seed=0).score(nerf_mesh(nerf, scene, vol, kfs)).as_dict()
        record["surface"] = surface
        print("fused-depth mesh: " + ", ".join(f"{k} {v:.3f}" for k, v in surface.items()
                                               if isinstance(v, float)) + f" ({time.perf_counter() - t:.0f} s)")
    t = time.perf_counter()
    for X, g in zip(views[:4], guesses):
        nerf.render(cam, X, depth_guess=g)
    per_view = (time.perf_counter() - t) / min(4, len(views))
    print(f"full render of a {cam.width} x {cam.height} view (the evaluation's): {per_view:.2f} s")
    t = time.perf_counter()
    for X in views[:5]:
        nerf.view_uncertainty(cam, [X])
    one = 1000 * (time.perf_counter() - t) / 5
    poses = validation[:100]
    t = time.perf_counter()
    nerf.view_uncertainty(cam, poses)
    hundred = 1000 * (time.perf_counter() - t)
    print(f"uncertainty query (1000 rays): {one:.1f} ms for one view, {hundred:.0f} ms for 100 views batched")
    print(f"skipped (non-finite) steps: {nerf.skipped_steps}")
    if args.json:
        import json

        with open(args.json, "w") as f:
            json.dump(record, f, indent=1)


if __name__ == "__main__":
    main()
