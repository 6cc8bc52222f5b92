"""Re-score stored missions' surfaces under the current surface protocol, without
re-rendering their test views: the NeRF's ``mesh.ply`` and the fine-TSDF reference's
``fine_tsdf_mesh.ply`` of each run folder, against the scene's ground truth (the same
300k-point sample a mission's evaluation draws), beside the figures its ``metrics.json``
recorded when it ran.

    python benchmarks/surface_rescore.py runs/quality/cabin-v6-seed0 runs/quality/cabin-v6-seed1

Prints, per run: Completion and C.R. over the observable ground truth (the protocol's
figures) and over the whole surface in the box (``whole``), the recorded C.R., Accuracy,
the fine TSDF's figures, the observable share, the seen fraction (of the observable
surface) and the ceiling.  ``gainfield evaluate RUN`` re-scores a run completely
(images too) and writes its ``evaluation.json``.
"""

import argparse
import json
import time
from pathlib import Path

import trimesh

from gainfield.evaluation import seen_fraction
from gainfield.keyframe import load_keyframes
from gainfield.metrics import SurfaceEvaluator
from gainfield.scene import load_scene


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="mission folders (with metrics.json, "
                    "mesh.ply, fine_tsdf_mesh.ply, keyframes/)")
    ap.add_argument("--json", type=Path, help="write every run's figures there")
    args = ap.parse_args(argv)
    evaluators, out = {}, []
    for run in args.runs:
        f = run / "metrics.json"
        if not f.is_file():
            raise SystemExit(f"{run}: no metrics.json (not a mission folder)")
        recorded = json.loads(f.read_text())
        scenario = recorded["scenario"]
        key = (scenario["scene"], scenario.get("scene_overrides") or None)
        if key not in evaluators:
            t = time.perf_counter()
            scene = load_scene(key[0], overrides=key[1])
            evaluators[key] = SurfaceEvaluator(scene, count=recorded["scenario"]["evaluation"]["points"], seed=0)
            print(f"{key[0]}: ground truth sampled, observable share "
                  f"{evaluators[key].observable.mean():.4f} ({time.perf_counter() - t:.1f} s)")
        ev = evaluators[key]
        row = {"run": str(run)}
        for name, label in (("mesh.ply", "nerf"), ("fine_tsdf_mesh.ply", "fine_tsdf")):
            if (run / name).is_file():
                row[label] = ev.score(trimesh.load(run / name, process=False)).as_dict()
        row["seen_fraction"] = seen_fraction(ev.ground_truth_points, load_keyframes(run / "keyframes"),
                                             ev.threshold)
        row["ceiling"] = ev.ceiling().as_dict()
        old = recorded.get("evaluation", {})
        n, fine = row.get("nerf", {}), row.get("fine_tsdf", {})
        print(f"{run}:\n  NeRF  Acc {n.get('accuracy_cm', float('nan')):6.2f} cm  Comp "
              f"{n.get('completion_cm', float('nan')):6.2f} cm (whole "
              f"{n.get('whole_surface', {}).get('completion_cm', float('nan')):6.2f})  C.R. "
              f"{n.get('completion_ratio', float('nan')):.4f} (whole "
              f"{n.get('whole_surface', {}).get('completion_ratio', float('nan')):.4f}; recorded "
              f"{old.get('completion_ratio') or float('nan'):.4f})\n"
              f"  fine TSDF  Acc {fine.get('accuracy_cm', float('nan')):6.2f} cm  Comp "
              f"{fine.get('completion_cm', float('nan')):6.2f} cm  C.R. "
              f"{fine.get('completion_ratio', float('nan')):.4f} (whole "
              f"{fine.get('whole_surface', {}).get('completion_ratio', float('nan')):.4f})\n"
              f"  observable {n.get('observable_fraction', float('nan')):.4f}  seen "
              f"{row['seen_fraction']:.3f} (recorded {old.get('seen_fraction') or float('nan'):.3f}, "
              f"then of the whole surface)  ceiling C.R. {row['ceiling']['completion_ratio']:.3f}")
        out.append(row)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
