"""Full-size missions of the shipped scenes, end to end, beside the paper's figures.

    python benchmarks/mission_benchmark.py [--scenes cabin childroom alexander]
                                           [--methods V6] [--seed 0] [--out runs/bench]
                                           [--test-views 0] [--no-per-step]

One mission per (scene, method) at the scene's full size (400 x 400 images, the scene's
view budget).  Prints, per mission: status, total wall time with its breakdown (flight loop
= simulation, rendering, TSDF, NeRF training during the flight and planning; final NeRF
training; evaluation), planning time T_GP and mean T_SP, planned steps and how many of them
ended without reaching their goal, path length, views, and the metrics (C.R. at the scene's
threshold: 1 cm cabin, 5 cm childroom, 15 cm alexander) beside the paper's (Table I, V6 and
V1).  ``--test-views N`` scores an evenly spread N of the scene's 160 test views (0: all; a
smaller set is cheaper and its s.e.m. larger, it is printed).  Goal on 2 cores: each V6
mission within 15 minutes, no streak of unreachable goals.
"""

import argparse
import json

from gainfield.diagrams.mission import run_mission
from gainfield.diagrams.scenario import Scenario
from gainfield.paper import paper_figures

def unreachable_steps(result) -> int:
    return sum(1 for s in result["steps"] if s["status"].startswith("goal unreachable"))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", nargs="+", default=["cabin", "childroom", "alexander"])
    parser.add_argument("--methods", "--variants", dest="methods", nargs="+", default=["V6"])
    parser.add_argument("--out", default="runs/bench")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--test-views", type=int, default=0, help="test views scored (0: all 160)")
    parser.add_argument("--no-per-step", action="store_true", help="skip the per-step quality curve")
    args = parser.parse_args()
    rows = []
    for scene in args.scenes:
        for v in args.methods:
            s = Scenario(scene=scene, method=v, seed=args.seed)
            s.evaluation.test_views = args.test_views
            s.evaluation.per_step = not args.no_per_step
            r = run_mission(s, f"{args.out}/{scene}-{v.lower()}-seed{args.seed}", progress=False,
                            overwrite=True)
            rows.append((scene, v, r, r.get("evaluation", {})))
            print(json.dumps({"scene": scene, "method": v, "status": r["status"],
                              "wall_time_s": r["wall_time_s"], "wall_time_total_s": r["wall_time_total_s"]},
                             default=float), flush=True)
    nan = float("nan")

    def get(ev, k):  # an evaluation error (e.g. a near-empty mesh) leaves a figure None
        v = ev.get(k)
        return nan if v is None else v
    print(f"\n{'scene':10s} {'':3s} {'PSNR':>6s} {'s.e.m.':>6s} {'SSIM':>5s} {'Acc cm':>7s} {'Comp cm':>8s} "
          f"{'C.R.':>5s} {'T_SP s':>7s} {'T_GP s':>7s} {'steps':>5s} {'unrch':>5s} {'P.L. m':>7s} {'views':>5s} "
          f"{'wall s':>7s}  status")
    for scene, v, r, ev in rows:
        sem = get(ev, "psnr_sem")
        print(f"{scene:10s} {v:3s} {get(ev, 'psnr'):6.2f} {sem:6.2f} {get(ev, 'ssim'):5.2f} "
              f"{get(ev, 'accuracy_cm'):7.2f} {get(ev, 'completion_cm'):8.2f} "
              f"{get(ev, 'completion_ratio'):5.2f} {r['T_SP_mean_s'] or 0:7.2f} {r['T_GP_s']:7.1f} "
              f"{len(r['steps']):5d} {unreachable_steps(r):5d} {r['path_length_m']:7.2f} {r['views_captured']:5d} "
              f"{r['wall_time_total_s']:7.0f}  {r['status']}")
        for err in (ev.get("surface_error"), r.get("evaluation_error")):
            if err:
                print(f"{'':14s} evaluation error: {err.strip().splitlines()[-1]}")
        p = paper_figures(scene, v)
        if p:
            print(f"{'':10s} {'':3s} {p['psnr']:6.2f} {'':6s} {'':5s} {p['accuracy_cm']:7.2f} "
                  f"{p['completion_cm']:8.2f} {p['completion_ratio']:5.2f} {'':7s} {p['T_GP_s']:7.0f} "
                  f"{'':5s} {'':5s} {p['path_length_m']:7.2f}   (paper, 2x RTX 3090)")


if __name__ == "__main__":
    main()
