"""Ray's overhead in ``gainfield benchmark``: a grid of 4 tiny missions (cabin, V5 and V6,
seeds 0 and 1, the test suite's tiny scenario) run through Ray, against the same 4 run one
after another in this process, side by side in one run.

    python benchmarks/ray_overhead_benchmark.py [--out runs/ray_overhead] [--cpus 2]

Prints both wall times, the Ray grid's per-task threads and CPUs, and whether the figures
of the two agree (they must: each mission is seeded and runs with the same thread count).
"""

import argparse
import shutil
import sys
import time
from pathlib import Path


from gainfield.diagrams.benchmark import Grid, grid_runs, run_grid, scenario_for
from gainfield.diagrams.mission import run_mission


def tiny_yaml(folder: Path) -> Path:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from test_mission import write_tiny_scenario  # the test suite's tiny scenario, one definition

    folder.mkdir(parents=True, exist_ok=True)
    return write_tiny_scenario(folder)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="runs/ray_overhead")
    parser.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray")
    args = parser.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    g = Grid(scenes=["cabin"], methods=["V5", "V6"], seeds=[0, 1], out=str(out / "ray"),
             scenario=str(tiny_yaml(out)), threads_per_task=1)
    t = time.perf_counter()
    seq = {}
    for run in grid_runs(g):
        r = run_mission(scenario_for(g, run), out / "sequential" / run.key, progress=False)
        seq[run.key] = r["evaluation"]["psnr"]
    t_seq = time.perf_counter() - t
    t = time.perf_counter()
    result = run_grid(g, progress=False, num_cpus=args.cpus, echo=lambda s: None)
    t_ray = time.perf_counter() - t
    rows = {r["method"]: r for r in result["table"]}
    agree = all(abs(seq[f"cabin/{m}/seed{k}"] - v) == 0.0
                for m in ("V5", "V6") for k, v in zip(rows[m]["seeds"], rows[m]["figures"]["psnr"]["values"]))
    print(f"4 tiny missions, 1 torch thread each: one after another in this process {t_seq:.1f} s; "
          f"through gainfield benchmark on a local Ray of {args.cpus} CPUs {t_ray:.1f} s "
          f"(ratio {t_ray / t_seq:.2f}); figures identical: {agree}; failed: {list(result['failed'])}")


if __name__ == "__main__":
    main()
