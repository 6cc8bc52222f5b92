"""How well g_phi ranks candidate views it was not fitted on, for ways of fitting it.

    python benchmarks/gain_field_benchmark.py [--keyframes 8] [--train 300] [--positions 8]

Setting (as planner_benchmark.py): ``--keyframes`` views on half a ring around the cabin,
fused into the coarse TSDF, a NeRF trained ``--train`` steps on them.  At each of
``--positions`` vehicle positions around the ring, V6's candidates are drawn and scored
as a planning step scores them (uniform free locations in the sampling ball, the TSDF
filter's top 3 directions, the NeRF gain of Eq. 4, the best direction's gain normalised
by the largest), plus 100 further locations scored the same way and never fitted (the
held-out set).  Each fit is scored by the Spearman rank correlation of its predictions
with the held-out gains (mean +- sd over positions) and its fit time:

- ``paper``: all N_loc = 100 samples, 300 full-batch Adam epochs, MSE (the default);
- ``80%``: 80 of them (the fit this project used before);
- ``1000 epochs``; ``rank target`` (the gains' ranks scaled to [0, 1]: a smoother target);
  ``sqrt target``; ``200 samples`` (twice the NeRF scoring at sampling time).

This chose the default (the paper's fit), see the README.
"""

import math
import time

import numpy as np

import _half_ring
from gainfield.planner import GainFieldMLP, GainFieldPlanner, PlannerConfig, spearman


def main():
    parser = _half_ring.parser(__doc__)
    parser.add_argument("--positions", type=int, default=8)
    args = parser.parse_args()
    ring = _half_ring.half_ring(args.keyframes, args.train, args.threads)
    scene, cam, c, vol, nerf, lo, hi = (ring.scene, ring.cam, ring.center, ring.volume, ring.nerf,
                                        ring.lo, ring.hi)
    cfg = PlannerConfig.for_scene(scene, "V6", uncertainty_rays=400)
    fits = {"paper": (1.0, 300, None), "80%": (0.8, 300, None), "1000 epochs": (1.0, 1000, None),
            "rank target": (1.0, 300, "rank"), "sqrt target": (1.0, 300, "sqrt"),
            "200 samples": (2.0, 300, None)}
    rho = {k: [] for k in fits}
    secs = {k: [] for k in fits}
    for j in range(args.positions):
        a = 2 * math.pi * j / args.positions
        p_s = c + np.array([3.6 * math.cos(a), 3.6 * math.sin(a), 0.3 + 0.8 * (j % 2)])
        planner = GainFieldPlanner(cfg, cam, lo, hi, c, scene.config.planning.d_f)
        free = planner.free_locations(vol, p_s, cfg.l_s)
        # 300 distinct free locations of the sampling ball: 200 to fit, 100 held out
        locs = free[np.random.default_rng(j).choice(len(free), size=300, replace=False)]
        views = planner.best_directions(vol, nerf, locs)
        g = np.array([v.gain for v in views])
        fit_locs, fit_g, held_locs, held_g = locs[:200], g[:200], locs[200:], g[200:]
        for name, (share, epochs, target) in fits.items():
            n = int(round(share * 100))
            y = fit_g[:n] / max(fit_g[:n].max(), 1e-12)
            if target == "rank":
                y = np.argsort(np.argsort(y)) / max(1, n - 1)
            elif target == "sqrt":
                y = np.sqrt(y)
            t = time.perf_counter()
            model = GainFieldMLP(lo, hi, cfg.mlp_width, cfg.mlp_layers, cfg.seed)
            model.fit(fit_locs[:n], y, epochs, cfg.mlp_lr)
            secs[name].append(time.perf_counter() - t)
            rho[name].append(spearman(model.predict(held_locs), held_g))
        print(f"position {j + 1}/{args.positions}: " + ", ".join(f"{k} {v[-1]:.2f}" for k, v in rho.items()),
              flush=True)
    print(f"cabin, {args.keyframes} keyframes, NeRF trained {args.train} steps, {args.positions} positions, "
          f"100 held-out locations each, torch threads {args.threads}")
    print(f"{'fit':14s} {'held-out Spearman':>18s} {'sd':>5s} {'minus paper (paired)':>21s} {'fit s':>6s}")
    base = np.array(rho["paper"], float)
    for name in fits:
        v = np.array(rho[name], float)
        d = v - base
        sem = np.nanstd(d, ddof=1) / math.sqrt(len(d)) if len(d) > 1 else float("nan")
        print(f"{name:14s} {np.nanmean(v):18.3f} {(np.nanstd(v, ddof=1) if len(v) > 1 else math.nan):5.3f} "
              f"{np.nanmean(d):+14.3f} +- {sem:4.3f} {np.mean(secs[name]):6.2f}")


if __name__ == "__main__":
    main()
