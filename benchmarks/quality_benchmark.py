"""Reconstruction quality of full missions over seeds, under the evaluation protocol.

    python benchmarks/quality_benchmark.py [--scene cabin] [--method V6] [--seeds 0 1 2]
                                           [--out runs/quality] [--table-only]
                                           [--from-grid runs/bench]

Runs (or, when its folder already holds a finished, evaluated mission, re-reads) one
full-size mission per seed; or, with ``--from-grid``, takes the missions that
``gainfield benchmark`` flew into that folder (``<scene>/<method>/seed<k>``) and, where
they were scored on fewer than all of the scene's test views, re-scores each stored
mission on all of them (``gainfield evaluate RUN --test-views 0``, written to the run's
``evaluation.json``; its ``metrics.json`` is left as it is; the re-score's wall time stands
for the evaluation's). Then it prints per seed and as mean +- 95% interval (Student t over
seeds): PSNR / SSIM / depth L1 on the scene's test views (each seed's own s.e.m.
over views beside it), Accuracy / Completion / C.R., the seen fraction, the rank
correlation of predicted uncertainty with error, the fine-TSDF reference of the same
keyframes, the protocol's ceiling, the paper's figures and the issue's goals, and the wall
time split into flight (of which NeRF training and planning), final training and
evaluation.  Goals on 2 cores (cabin V6): PSNR >= 27 dB, SSIM >= 0.85, Acc <= 2 cm,
Comp <= 1.5 cm, C.R. >= 0.6, whole mission <= 600 s.
"""

import argparse
import json
import math
from pathlib import Path


from gainfield.evaluation import t_interval
from gainfield.paper import paper_figures

GOALS = {"psnr": ">= 27", "ssim": ">= 0.85", "accuracy_cm": "<= 2", "completion_cm": "<= 1.5",
         "completion_ratio": ">= 0.6", "wall_time_total_s": "<= 600"}
ROWS = [("psnr", "PSNR dB"), ("ssim", "SSIM"), ("depth_l1_cm", "depth L1 cm"),
        ("accuracy_cm", "Acc cm"), ("completion_cm", "Comp cm"), ("completion_ratio", "C.R."),
        ("surface.whole_surface.completion_cm", "Comp cm, whole"),
        ("surface.whole_surface.completion_ratio", "C.R., whole"),
        ("surface.observable_fraction", "observable"),
        ("seen_fraction", "seen fraction"), ("uncertainty_error_spearman", "unc.-error rho")]


def figure(record: dict | None, key: str) -> float | None:
    """``record[key]``, a dotted key read through nested records (None where absent: a run
    scored before the figure existed)."""
    for part in key.split("."):
        if not isinstance(record, dict) or part not in record:
            return None
        record = record[part]
    return record


def finished(folder: Path) -> dict | None:
    f = folder / "metrics.json"
    if not f.is_file():
        return None
    r = json.loads(f.read_text())
    return r if "evaluation" in r and r.get("status") != "running" else None


def from_grid(folder: Path, table_only: bool) -> dict | None:
    """A grid mission's record with its evaluation on all of the scene's test views: the
    stored ``evaluation.json`` when it scored the whole test set, else a fresh re-score
    (unless ``table_only``); the evaluation's wall time replaces the mission's own."""
    r = finished(folder)
    if r is None:
        return None
    stored = folder / "evaluation.json"
    ev = json.loads(stored.read_text()) if stored.is_file() else None
    if ev is None or ev.get("protocol", {}).get("scenario", {}).get("test_views") != 0:
        if table_only:
            return None
        from gainfield.diagrams.evaluate import rescore

        ev = rescore(folder, test_views=0)
    r = dict(r, evaluation=ev)
    wall = dict(r["wall_time_s"], evaluation_s=sum(ev["wall_s"].values()))
    r["wall_time_s"] = wall
    r["wall_time_total_s"] = wall["flight_loop_s"] + wall["final_training_s"] + wall["evaluation_s"]
    return r


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="cabin")
    parser.add_argument("--method", default="V6")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", default="runs/quality")
    parser.add_argument("--table-only", action="store_true", help="aggregate what is there, run nothing")
    parser.add_argument("--from-grid", metavar="DIR",
                        help="use the missions `gainfield benchmark --out DIR` flew, re-scored on all test views")
    parser.add_argument("--threads", type=int, default=2, help="torch threads of a --from-grid re-score")
    args = parser.parse_args()
    if args.from_grid:
        import torch

        torch.set_num_threads(args.threads)
    runs = []
    for seed in args.seeds:
        if args.from_grid:
            r = from_grid(Path(args.from_grid) / args.scene / args.method / f"seed{seed}", args.table_only)
            if r is not None:
                runs.append((seed, r))
            continue
        folder = Path(args.out) / f"{args.scene}-{args.method.lower()}-seed{seed}"
        r = finished(folder)
        if r is None and not args.table_only:
            from gainfield.diagrams.mission import run_mission
            from gainfield.diagrams.scenario import Scenario

            r = run_mission(Scenario(scene=args.scene, method=args.method, seed=seed), folder,
                            progress=False, overwrite=True)  # an unfinished earlier attempt
        if r is not None and "evaluation" in r:
            runs.append((seed, r))
    if not runs:
        print("no finished runs")
        return
    paper = paper_figures(args.scene, args.method)
    print(f"{args.scene} {args.method}: {len(runs)} seeds ({', '.join(str(s) for s, _ in runs)}), "
          f"{runs[0][1]['evaluation']['views_evaluated']} test views each")
    head = f"{'figure':16s}" + "".join(f"{'seed ' + str(s):>16s}" for s, _ in runs)
    print(head + f"{'mean +- 95% CI':>18s}{'fine TSDF':>11s}{'ceiling':>9s}{'paper':>8s}{'goal':>8s}")
    for key, label in ROWS:
        vals, cells = [], []
        for _, r in runs:
            ev = r["evaluation"]
            x = figure(ev, key)
            x = float("nan") if x is None else x
            vals.append(x)
            sem = ev.get("images", {}).get(key, {}).get("sem") if key in ("psnr", "ssim", "depth_l1_cm") else None
            cells.append(f"{x:9.3f}" + (f" +-{sem:4.2f}" if sem is not None and math.isfinite(sem) else " " * 7))
        m, h = t_interval(vals)
        sub = key.removeprefix("surface.")  # the ceiling's record is a surface record
        fine = [figure(r["evaluation"].get("fine_tsdf"), key) for _, r in runs]
        fm, _ = t_interval([f for f in fine if f is not None])
        ceil = [figure(r["evaluation"].get("ceiling"), sub) for _, r in runs]
        cm, _ = t_interval([c for c in ceil if c is not None])
        print(f"{label:16s}" + "".join(f"{c:>16s}" for c in cells) + f"{m:10.3f} +- {h:5.3f}"
              + f"{fm:11.3f}" + f"{cm:9.3f}" + f"{paper.get(key, float('nan')):8.2f}"
              + f"{GOALS.get(key, ''):>8s}")
    print("\nwall time (s)")
    keys = ["flight_loop_s", "nerf_training_in_flight_s", "planning_in_flight_s",
            "per_step_evaluation_in_flight_s", "final_training_s", "evaluation_s"]
    for k in keys:
        vals = [r["wall_time_s"].get(k, float("nan")) for _, r in runs]
        m, h = t_interval(vals)
        print(f"  {k:34s}" + "".join(f"{v:9.1f}" for v in vals) + f"   mean {m:7.1f} +- {h:5.1f}")
    vals = [r["wall_time_total_s"] for _, r in runs]
    m, h = t_interval(vals)
    print(f"  {'whole mission':34s}" + "".join(f"{v:9.1f}" for v in vals) + f"   mean {m:7.1f} +- {h:5.1f}"
          f"   goal {GOALS['wall_time_total_s']}")
    print(f"  views {[r['views_captured'] for _, r in runs]}, path m "
          f"{[round(r['path_length_m'], 1) for _, r in runs]}, status {[r['status'] for _, r in runs]}")


if __name__ == "__main__":
    main()
