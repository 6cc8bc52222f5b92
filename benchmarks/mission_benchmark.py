"""The default cabin mission end to end, V6 and V1 side by side.

    python benchmarks/mission_benchmark.py [--variants V6 V1] [--out runs/bench]

Prints, per variant: total wall time with its breakdown (flight loop = simulation,
rendering, TSDF, NeRF training during the flight and planning; final NeRF training;
evaluation), planning time T_GP and mean T_SP, path length, views, and the metrics, beside
the paper's (Table I, cabin).  Goal on 2 cores: the whole V6 mission within 10 minutes.
"""

import argparse
import json

from gainfield.diagrams.mission import run_mission
from gainfield.diagrams.scenario import Scenario

PAPER = {"V6": {"psnr": 28.47, "accuracy_cm": 1.04, "completion_cm": 1.01, "completion_ratio": 0.76,
                "T_GP_s": 388.0, "path_length_m": 40.98},
         "V1": {"psnr": 25.69, "accuracy_cm": 1.56, "completion_cm": 1.16, "completion_ratio": 0.68,
                "T_GP_s": 5109.0, "path_length_m": 44.86}}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", nargs="+", default=["V6", "V1"])
    parser.add_argument("--out", default="runs/bench")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows = []
    for v in args.variants:
        r = run_mission(Scenario(scene="cabin", variant=v, seed=args.seed), f"{args.out}/cabin-{v.lower()}",
                        progress=False)
        ev = r.get("evaluation", {})
        rows.append((v, r, ev))
        print(json.dumps({"variant": v, "status": r["status"], "wall_time_s": r["wall_time_s"],
                          "wall_time_total_s": r["wall_time_total_s"]}, default=float))
    print(f"\n{'':4s} {'PSNR':>6s} {'SSIM':>5s} {'Acc cm':>7s} {'Comp cm':>8s} {'C.R.':>5s} {'T_SP s':>7s} "
          f"{'T_GP s':>7s} {'P.L. m':>7s} {'views':>5s} {'wall s':>7s}")
    for v, r, ev in rows:
        print(f"{v:4s} {ev.get('psnr', float('nan')):6.2f} {ev.get('ssim', float('nan')):5.2f} "
              f"{ev.get('accuracy_cm', float('nan')):7.2f} {ev.get('completion_cm', float('nan')):8.2f} "
              f"{ev.get('completion_ratio', float('nan')):5.2f} {r['T_SP_mean_s'] or 0:7.2f} {r['T_GP_s']:7.1f} "
              f"{r['path_length_m']:7.2f} {r['views_captured']:5d} {r['wall_time_total_s']:7.0f}")
        p = PAPER.get(v)
        if p:
            print(f"{'':4s} {p['psnr']:6.2f} {'':5s} {p['accuracy_cm']:7.2f} {p['completion_cm']:8.2f} "
                  f"{p['completion_ratio']:5.2f} {'':7s} {p['T_GP_s']:7.0f} {p['path_length_m']:7.2f}   (paper, 2x RTX 3090)")


if __name__ == "__main__":
    main()
