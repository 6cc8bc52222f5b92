"""How much final training a mission's NeRF is worth, on the validation views.

    python benchmarks/schedule_benchmark.py RUN [--extra 0 500 1000 2000] [--views 24] [--lr-end 0.1]
    python benchmarks/schedule_benchmark.py RUN --extra 0 1000 --set w_depth=5

Loads a stored mission (its keyframes and its NeRF after the final training, with the
optimiser's and generators' states, so training on continues exactly as a longer final
training would), trains it on in steps to each ``--extra`` count of further iterations,
and scores each on ``--views`` evenly spread *validation* views (never the test views):
PSNR (mean +- s.e.m.), SSIM, depth L1, and the fused-depth mesh's Acc / Comp / C.R. against
the ground truth, with the training seconds.  This chooses ``nerf.final_iterations``.
With ``--lr-end F`` each increment is trained with the learning rates decaying
geometrically to F times their base (``nerf.final_lr_end``, an annealed final training).
With ``--set FIELD=VALUE`` the further training runs with those NerfConfig fields changed
(e.g. a loss weight): against a run without it from the same stored state, a paired
comparison of the change.
"""

import argparse
import dataclasses
import time

import torch

from gainfield.diagrams.evaluate import load_run
from gainfield.evaluation import Evaluation, evaluate_nerf
from gainfield.nerf import config_overrides

# NerfConfig fields that the stored model was built with: no further training can change them.
BUILT_FIELDS = {"resolutions", "channels", "hidden", "init_density", "init_variance", "seed", "device",
                "focus_share", "focus_lo", "focus_hi"}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="a mission's results folder")
    parser.add_argument("--extra", type=int, nargs="+", default=[0, 500, 1000, 2000])
    parser.add_argument("--views", type=int, default=24, help="validation views scored")
    parser.add_argument("--lr-end", type=float, default=1.0,
                        help="each increment's learning rates decay to this factor of their base")
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="NerfConfig fields changed for the further training, e.g. w_depth=5")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    try:
        overrides = config_overrides(args.set)
    except ValueError as e:
        parser.error(f"--set: {e}")
    built = sorted(set(overrides) & BUILT_FIELDS)
    if built:
        parser.error(f"--set: {', '.join(built)} shape the stored model and cannot change for its "
                     "further training (train a new model with nerf_benchmark.py --set instead)")
    torch.set_num_threads(args.threads)
    s, scene, keyframes, nerf, volume, _ = load_run(args.run)
    ev = Evaluation(scene, keyframes[0].camera(), points=s.evaluation.points, subset=args.views,
                    split="validation")
    base = nerf.iteration
    if overrides:
        nerf.cfg = dataclasses.replace(nerf.cfg, **overrides)
        print("overrides for the further training:", overrides)
    print(f"{args.run}: NeRF at {base} iterations ({s.nerf.final_iterations} of them final), "
          f"{len(keyframes)} keyframes, {len(ev.views)} validation views")
    print(f"{'extra':>6s} {'iters':>6s} {'train s':>7s} {'PSNR':>6s} {'s.e.m.':>6s} {'SSIM':>5s} "
          f"{'depth cm':>8s} {'Acc cm':>7s} {'Comp cm':>8s} {'C.R.':>5s}")
    done = 0
    train_s = 0.0
    for extra in sorted(args.extra):
        t = time.perf_counter()
        nerf.train(extra - done, lr_end=args.lr_end)
        train_s += time.perf_counter() - t
        done = extra
        rec, _ = evaluate_nerf(ev, nerf, volume, keyframes, s.evaluation.mesh_method,
                               s.evaluation.mesh_resolution or scene.config.planning.l_res / 5.0)

        def f(key, digits=2):
            v = rec.get(key)
            return "-" if v is None else f"{v:.{digits}f}"

        print(f"{extra:6d} {nerf.iteration:6d} {train_s:7.1f} {f('psnr'):>6s} {f('psnr_sem'):>6s} "
              f"{f('ssim', 3):>5s} {f('depth_l1_cm'):>8s} {f('accuracy_cm'):>7s} {f('completion_cm'):>8s} "
              f"{f('completion_ratio', 3):>5s}", flush=True)


if __name__ == "__main__":
    main()
