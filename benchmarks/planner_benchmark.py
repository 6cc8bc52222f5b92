"""Planning-step time breakdown on the cabin for every variant V1..V6, the TSDF filter's
batch against the one-view-at-a-time cost it replaced, and the gain-query speed-up of g_phi
over direct NeRF queries, measured side by side in one run.

    python benchmarks/planner_benchmark.py [--keyframes 8] [--train 300]

Setting: ``--keyframes`` views captured on a ring around the cabin, fused into the coarse
TSDF, and a NeRF trained ``--train`` steps on them; then one planning step of each
variant from the same position.  Prints T_s, T_train, T_query (with N_query), T_planner,
T_SP, T_views and the whole step T_plan per variant, g_phi's rank correlation on held-back
samples, and N / T_query for g_phi and for the NeRF.  Goals on 2 cores: T_SP <= 1 s for V6
(the paper: 1.77 s on two RTX 3090); a V6 step <= 60 s / 21 steps ~ 2.9 s (T_GP <= 60 s
for the cabin mission); a map with no free space gives up in < 5 s.
"""

import time

import numpy as np

import _half_ring
from gainfield.camera import view_pose
from gainfield.planner import GainFieldPlanner, PlannerConfig, fit_gain_field
from gainfield.tsdf import make_volume_factory


def main():
    parser = _half_ring.parser(__doc__)
    args = parser.parse_args()
    ring = _half_ring.half_ring(args.keyframes, args.train, args.threads)
    scene, cam, c, vol, nerf, lo, hi = (ring.scene, ring.cam, ring.center, ring.volume, ring.nerf,
                                        ring.lo, ring.hi)
    p_s = c + np.array([3.6, 0.0, 0.3])
    print(f"cabin, {args.keyframes} keyframes, NeRF trained {args.train} steps, torch threads {args.threads}")
    print(f"{'variant':8s} {'T_s':>7s} {'T_train':>8s} {'T_query':>8s} {'N_query':>8s} "
          f"{'T_planner':>9s} {'T_SP':>7s} {'T_views':>7s} {'T_plan':>7s} {'rho':>5s} {'path m':>7s} views status")
    for variant in ("V6", "V5", "V4", "V3", "V2", "V1"):
        cfg = PlannerConfig.for_scene(scene, variant, uncertainty_rays=400)
        planner = GainFieldPlanner(cfg, cam, lo, hi, c, scene.config.planning.d_f)
        t0 = time.perf_counter()
        res = planner.plan_step(vol, nerf, p_s)
        t = res.timing
        t_plan = time.perf_counter() - t0 - t["T_diagnostics"]
        rho = res.extra.get("gphi_spearman_heldout", float("nan"))
        print(f"{variant:8s} {t['T_s']:7.2f} {t['T_train']:8.3f} {t['T_query']:8.3f} {res.n_query:8d} "
              f"{t['T_planner']:9.3f} {t['T_SP']:7.3f} {t['T_views']:7.2f} {t_plan:7.2f} {rho:5.2f} "
              f"{res.path_length():7.2f} {len(res.views):5d} {res.status}")
    # The TSDF filter's ray casts: one compiled batch of every candidate direction, against
    # the numpy cast it replaced (tests/tsdf_reference.py), one view at a time.
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from tsdf_reference import cast_rays_reference

    cfg = PlannerConfig.for_scene(scene, "V6", uncertainty_rays=400)
    planner = GainFieldPlanner(cfg, cam, lo, hi, c, scene.config.planning.d_f)
    locs, _ = planner.sample_locations(vol, p_s)
    poses = np.array([view_pose(p, y, pt) for p in locs for y, pt in planner.directions(p)])
    vol.cast_rays_batch(poses[:2], planner.filter_rays)   # compile (cached after the first run)
    t = time.perf_counter()
    batch = vol.cast_rays_batch(poses, planner.filter_rays)
    t_batch = time.perf_counter() - t
    t = time.perf_counter()
    ref = [cast_rays_reference(vol, X, planner.filter_rays)[0] for X in poses[:150]]
    t_numpy = (time.perf_counter() - t) / 150 * len(poses)
    assert np.allclose(batch.depth[:150], np.array(ref), rtol=0, atol=1e-9)
    print(f"TSDF filter ray casts, {len(poses)} views x {cfg.filter_rays} rays: compiled batch "
          f"{t_batch:.3f} s, numpy one view at a time {t_numpy:.2f} s (extrapolated from 150; same depths)")
    # Side by side: the same query points through g_phi and through the NeRF.
    cfg = PlannerConfig.for_scene(scene, "V6", uncertainty_rays=400)
    planner = GainFieldPlanner(cfg, cam, lo, hi, c, scene.config.planning.d_f)
    locs, _ = planner.sample_locations(vol, p_s)
    best = planner.best_directions(vol, nerf, locs)
    gains = np.array([v.gain for v in best])
    model = fit_gain_field(locs, gains / gains.max(), lo, hi, cfg)
    pts = planner.free_locations(vol, p_s, cfg.l_s)[:200]
    t = time.perf_counter()
    for _ in range(26):  # one call per A* expansion (26 neighbours) in the planner
        model.predict(pts[:26])
    t_mlp = (time.perf_counter() - t) / (26 * 26)
    t = time.perf_counter()
    planner.point_gain_direct(vol, nerf, pts[:26])
    t_nerf = (time.perf_counter() - t) / 26
    print(f"gain query: g_phi {1e3 * t_mlp:.3f} ms/point ({1 / t_mlp:,.0f} points/s), "
          f"NeRF {1e3 * t_nerf:.1f} ms/point ({1 / t_nerf:,.1f} points/s), speed-up {t_nerf / t_mlp:,.0f}x")
    # No free space at all (the suite checks the outcome; the time to give up is here).
    full = make_volume_factory(scene)()
    full.count[:] = 1
    full.tsdf[:], full.weight[:] = -1.0, 1.0
    full.version += 1
    t = time.perf_counter()
    res = planner.plan_step(full, nerf, p_s)
    print(f"all-occupied map: '{res.status}' after widening to {res.radius_used:.1f} m "
          f"in {time.perf_counter() - t:.2f} s (goal < 5 s)")


if __name__ == "__main__":
    main()
