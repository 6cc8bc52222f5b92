"""The ``gainfield`` command line.

    gainfield mission --scene cabin --method V6 --seed 0 --out runs/cabin-v6
    gainfield mission --method AEP                     # or IPP, V1..V6, my_package.module:MyPlanner
    gainfield demo --scene cabin --out runs/demo      # fly a ring of views, capture RGB-D
    gainfield evaluate runs/cabin-v6                   # re-score a stored mission
    gainfield benchmark --methods V1 V6 --seeds 0 1 2  # a grid of missions on Ray, tabulated
    gainfield scenes                                   # list the shipped scenes
    gainfield scene-info PATH_OR_NAME [--overrides Y]  # load any scene and describe it
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def _set_threads(threads: int | None) -> None:
    n = threads or max(1, (os.cpu_count() or 2) - 1)  # leave a core to the software renderer
    os.environ.setdefault("OMP_NUM_THREADS", str(n))
    try:
        import torch

        torch.set_num_threads(n)
    except ImportError:
        pass


def _cmd_demo(args) -> int:
    from gainfield.diagrams.demo import run_demo

    summary = run_demo(args.scene, args.out, views=args.views, seed=args.seed,
                       image_scale=args.image_scale, live=args.live)
    print(json.dumps(summary, indent=2))
    if args.live:
        input("Meshcat stays open; press Enter to exit. ")
    return 0 if summary["views_captured"] == summary["views_planned"] else 1


def _cmd_mission(args) -> int:
    from gainfield.diagrams.mission import run_mission
    from gainfield.diagrams.scenario import load_scenario

    s = load_scenario(args.scenario, name=args.scenario_name, text=args.scenario_text)
    for field, value in (("scene", args.scene), ("method", args.method), ("seed", args.seed),
                         ("view_budget", args.views), ("image_scale", args.image_scale),
                         ("sim_time_limit", args.time_limit), ("device", args.device),
                         ("scene_overrides", args.scene_overrides), ("up_axis", args.up_axis)):
        if value is not None:
            setattr(s, field, value)
    if args.quick:
        from gainfield.diagrams.scenario import make_quick, validate

        validate(s, "the command line")  # before --quick narrows values (--image-scale 100 is an error)
        make_quick(s)
    label = "".join(c if c.isalnum() else "-" for c in s.method.lower())
    out = args.out or f"runs/{s.scene if '/' not in s.scene else 'scene'}-{label}-seed{s.seed}"
    result = run_mission(s, out, live=args.live, progress=not args.no_progress, overwrite=args.overwrite)
    ev = result.get("evaluation", {})
    summary = {k: result.get(k) for k in ("status", "views_captured", "path_length_m",
                                          "simulated_time_s", "T_GP_s", "min_clearance_m",
                                          "wall_time_total_s")}
    summary.update({k: ev.get(k) for k in ("psnr", "ssim", "accuracy_cm", "completion_cm",
                                          "completion_ratio")})
    print(json.dumps(summary, indent=2, default=float))
    if args.live:
        input("Meshcat stays open; press Enter to exit. ")
    if result.get("interrupted"):
        print(f"gainfield: interrupted; results written so far are kept in {out}", file=sys.stderr)
        return 130
    ok = result["status"] == "view budget captured" or (result["status"].startswith("planner finished")
                                                        and "stuck" not in result["status"])
    return 0 if ok else 1


def _cmd_evaluate(args) -> int:
    from gainfield.diagrams.evaluate import rescore

    r = rescore(args.run, out=args.out, test_views=args.test_views, fine_tsdf=not args.no_fine_tsdf,
                mesh_method=args.mesh_method, split=args.split)
    keys = ("psnr", "psnr_std", "views_evaluated", "ssim", "depth_l1_cm", "accuracy_cm",
            "completion_cm", "completion_ratio", "seen_fraction", "uncertainty_error_spearman")
    summary = {k: r.get(k) for k in keys}
    summary["ceiling"] = {k: r["ceiling"][k] for k in ("accuracy_cm", "completion_cm", "completion_ratio")}
    fine = r.get("fine_tsdf", {})
    summary["fine_tsdf"] = {k: fine.get(k) for k in ("psnr", "accuracy_cm", "completion_cm",
                                                      "completion_ratio", "error") if k in fine}
    print(json.dumps(summary, indent=2, default=float))
    return 0


def _cmd_benchmark(args) -> int:
    from gainfield.diagrams.benchmark import Grid, aggregate, load_grid, run_grid, write_plots, write_table

    g = load_grid(args.grid) if args.grid else Grid()
    for field in ("scenes", "methods", "seeds", "out", "scenario", "address"):
        value = getattr(args, field)
        if value is not None:
            setattr(g, field, value)
    if args.threads_per_task is not None:
        g.threads_per_task = args.threads_per_task
    g.quick = g.quick or args.quick
    g.rerun_failed = g.rerun_failed or args.rerun_failed
    if args.table_only:
        rows = aggregate(g)
        write_table(g, rows)
        write_plots(g, rows)
        print(f"table: {g.out}/table.md")
        return 0
    result = run_grid(g, progress=not args.no_progress)
    n = len(result["launched"])
    print(f"{n} run(s) launched, {len(result['finished'])} finished, {len(result['failed'])} failed, "
          f"{len(result['skipped'])} already done; table: {g.out}/table.md")
    for key, error in result["failed"].items():
        print(f"failed: {key}: {error.strip().splitlines()[-1] if error.strip() else error}", file=sys.stderr)
    return 1 if result["failed"] else 0


def _cmd_scenes(args) -> int:
    from gainfield.scene import SHIPPED_DIR, SHIPPED_SCENES

    for name in SHIPPED_SCENES:
        print(f"{name:10s} {SHIPPED_DIR / name / (name + '.yaml')}")
    return 0


def _cmd_scene_info(args) -> int:
    import dataclasses

    from gainfield.scene import load_scene

    scene = load_scene(args.scene, overrides=args.overrides, up_axis=args.up_axis)
    mesh = scene.ground_truth_mesh()
    info = {"name": scene.name, "source": str(scene.source),
            "render_files": [str(p.mesh_path) for p in scene.parts if p.mesh_path],
            "triangles": int(len(mesh.faces)), "bounds": mesh.bounds.tolist(),
            "config": dataclasses.asdict(scene.config)}
    print(json.dumps(info, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gainfield", description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=None,
                        help="torch/OpenMP threads (default: cores - 1, one is left for "
                             "the software renderer)")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="fly a ring of views around a scene and capture RGB-D "
                                       "images; writes keyframes and a Meshcat HTML replay")
    demo.add_argument("--scene", default="cabin",
                      help="shipped scene name, scene YAML, mesh or SDF/URDF (default: cabin)")
    demo.add_argument("--out", default="runs/demo", help="results folder (default: runs/demo)")
    demo.add_argument("--views", type=int, default=8, help="views on the ring (default: 8)")
    demo.add_argument("--seed", type=int, default=0, help="seed of the depth noise (default: 0)")
    demo.add_argument("--image-scale", type=float, default=1.0,
                      help="camera resolution factor, e.g. 0.25 for 100 x 100 (default: 1)")
    demo.add_argument("--live", action="store_true",
                      help="serve Meshcat on localhost:7000+ and print its URL")
    demo.set_defaults(func=_cmd_demo)

    mission = sub.add_parser(
        "mission", help="run a closed-loop reconstruction mission and write its results folder",
        description="Simulate a full mission in closed loop (quadrotor, RGB-D camera, TSDF "
                    "mapper, online NeRF, gain-field planner, tracker) and evaluate it. "
                    "Writes metrics.json, keyframes/, trajectory.csv, mesh.ply, heldout/ "
                    "images, plots and replay.html into --out.")
    mission.add_argument("--scene", default=None,
                         help="shipped scene (cabin, childroom, alexander), scene YAML, mesh or "
                              "SDF/URDF (default: the scenario's, cabin)")
    mission.add_argument("--method", "--variant", dest="method", default=None, metavar="METHOD",
                         help="planner: V1..V6 (the paper's Table I; default V6, the full method), "
                              "AEP or IPP (Table II's volumetric baselines), or "
                              "package.module:PlannerClass (a gainfield.planning.ViewPathPlanner "
                              "of your own); --variant is its old name")
    mission.add_argument("--seed", type=int, default=None, help="master seed (default 0)")
    mission.add_argument("--out", default=None,
                         help="results folder (default runs/<scene>-<method>-seed<seed>)")
    mission.add_argument("--scenario", default=None,
                         help="scenario YAML (fields of gainfield.diagrams.scenario.Scenario; with "
                              "--scenario-name, a YAML of named scenarios)")
    mission.add_argument("--scenario-name", default=None,
                         help="the scenario of that name in --scenario, or a built-in one (default, quick)")
    mission.add_argument("--scenario-text", default=None,
                         help="YAML of scenario fields applied last, e.g. '{nerf: {final_iterations: 1000}}'")
    mission.add_argument("--scene-overrides", default=None, help="YAML of scene fields to override")
    mission.add_argument("--up-axis", default=None, choices=["z", "y"],
                         help="the mesh file's up axis (default: the scene's, z); y turns a y-up "
                              ".obj/.ply/.stl upright")
    mission.add_argument("--views", type=int, default=None, help="view budget (default: the scene's)")
    mission.add_argument("--image-scale", type=float, default=None,
                         help="camera resolution factor (default 1: 400 x 400)")
    mission.add_argument("--time-limit", type=float, default=None, help="simulated seconds (default 900)")
    mission.add_argument("--device", default=None, choices=["auto", "cpu", "cuda"],
                         help="torch device for the NeRF (default auto)")
    mission.add_argument("--quick", action="store_true",
                         help="a small, fast mission (100 x 100 images, short training) to try things")
    mission.add_argument("--overwrite", action="store_true",
                         help="replace what --out holds (a non-empty results folder is refused otherwise)")
    mission.add_argument("--live", action="store_true", help="serve Meshcat live and print its URL")
    mission.add_argument("--no-progress", action="store_true", help="no progress bar")
    mission.set_defaults(func=_cmd_mission)

    evaluate = sub.add_parser(
        "evaluate", help="re-score a stored mission folder with the current evaluation protocol",
        description="Loads a mission folder's scenario, keyframes and NeRF, rebuilds its coarse "
                    "TSDF, and scores it on the scene's test views and surface (writes "
                    "evaluation.json into the folder, or --out).")
    evaluate.add_argument("run", help="a mission's results folder")
    evaluate.add_argument("--out", default=None, help="folder for evaluation.json (default: RUN)")
    evaluate.add_argument("--test-views", type=int, default=None,
                          help="evaluate an evenly spread subset of this many of the split's views "
                               "(default: the run's scenario's)")
    evaluate.add_argument("--split", default="test", choices=["test", "validation"],
                          help="the scene's held-out views to score: test (the reported figures, "
                               "evaluation.json) or validation (for choosing defaults and comparing "
                               "settings, evaluation_validation.json)")
    evaluate.add_argument("--no-fine-tsdf", action="store_true", help="skip the fine-TSDF reference")
    evaluate.add_argument("--mesh-method", default=None, choices=["fused_depth", "density"],
                          help="how the NeRF's surface is extracted (default: the run's scenario's)")
    evaluate.set_defaults(func=_cmd_evaluate)

    bench = sub.add_parser(
        "benchmark", help="run a grid of missions (scenes x methods x seeds) on Ray and tabulate them",
        description="Runs every (scene, method, seed) mission of the grid as a Ray task (a local Ray "
                    "on this machine's cores, or --address), resumably: finished runs are not run "
                    "again, failed ones are reported and retried with --rerun-failed. Writes "
                    "OUT/<scene>/<method>/seed<k>/ per run and OUT/table.md, table.csv, table.json "
                    "(mean and 95%% interval over seeds, the paper's values beside) and plots.")
    bench.add_argument("--grid", default=None, help="YAML file of the grid's fields (Grid in "
                                                    "gainfield.diagrams.benchmark); flags override it")
    bench.add_argument("--scenes", nargs="+", default=None, help="default: cabin childroom alexander")
    bench.add_argument("--methods", nargs="+", default=None, help="default: V1 ... V6")
    bench.add_argument("--seeds", nargs="+", type=int, default=None, help="default: 0 1 2")
    bench.add_argument("--out", default=None, help="results folder (default runs/bench)")
    bench.add_argument("--scenario", default=None, help="base scenario YAML for every run")
    bench.add_argument("--quick", action="store_true", help="every run at --quick size")
    bench.add_argument("--threads-per-task", type=int, default=None,
                       help="torch threads (and Ray CPUs) of each mission (default 1)")
    bench.add_argument("--address", default=None,
                       help="an existing Ray cluster: 'auto' or ray://host:port (default: a local Ray)")
    bench.add_argument("--rerun-failed", action="store_true", help="retry runs that failed before")
    bench.add_argument("--table-only", action="store_true", help="re-aggregate what is there, run nothing")
    bench.add_argument("--no-progress", action="store_true", help="no progress bar")
    bench.set_defaults(func=_cmd_benchmark)

    scenes = sub.add_parser("scenes", help="list the shipped scenes")
    scenes.set_defaults(func=_cmd_scenes)

    info = sub.add_parser("scene-info", help="load a scene (name, YAML, mesh or model file) "
                                             "and print its description")
    info.add_argument("scene")
    info.add_argument("--overrides", default=None, help="YAML file of scene fields to override")
    info.add_argument("--up-axis", default=None, choices=["z", "y"], help="the mesh file's up axis")
    info.set_defaults(func=_cmd_scene_info)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.threads is not None and args.threads < 1:
        print(f"gainfield: error: --threads must be >= 1, got {args.threads}", file=sys.stderr)
        return 2
    _set_threads(args.threads)
    from gainfield.config_io import ConfigError
    from gainfield.diagrams.evaluate import EvaluateError
    from gainfield.scene import SceneError

    try:
        return args.func(args)
    except (SceneError, ConfigError, EvaluateError) as e:
        print(f"gainfield: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gainfield: interrupted; results written so far are kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
