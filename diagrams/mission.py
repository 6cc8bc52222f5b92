"""The closed-loop mission: one Diagram from a Scenario, its run, and its results.

Diagram (each box a LeafSystem; see the architecture note):

    FlightStation (diagrams/flight.py: QuadrotorPlant -> VehicleGeometry -> SceneGraph ->
      RgbdSensor -> DepthNoise -> Capture; TrajectoryTracker -> rotor thrusts, gimbal)
    station.keyframes -> TsdfMapper.occupancy_map -> ViewPathPlannerSystem.plan -> station.plan
    station.keyframes -> NerfTrainer.nerf_field --------^   (the method's planner: V1..V6,
                                                             AEP, IPP or a user's)
    station.state, capture_count, plan_progress + planner.plan -> MissionMonitor (ends it)
    station.keyframes + planner.planner_diagnostics -> MissionRecorder, PlanVisualizer

``run_mission`` simulates with one ``AdvanceTo(sim_time_limit)``, which the MissionMonitor
ends when the view budget is captured (or the planner is done, or at a collision), then trains the NeRF ``final_iterations`` more
steps and evaluates: PSNR/SSIM on held-out views, Accuracy/Completion/C.R. of the NeRF
surface, path length, timing.  A method whose planner uses no model (AEP, IPP) trains no
NeRF: its reconstruction is the fine TSDF of its keyframes, scored by the same protocol.  An interruption (Ctrl-C, an error, a collision) still
writes the keyframes, the trajectory and whatever results exist.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
import traceback
from pathlib import Path

import numpy as np
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from gainfield import __version__
from gainfield.nerf import Nerf, NerfConfig, config_for_scene, field_box
from gainfield.planning import PlannerSetup, make_planner
from gainfield.scene import Scene, check_map_memory, load_scene
from gainfield.tsdf import make_volume_factory
from gainfield.diagrams.flight import MakeFlightStation
from gainfield.diagrams.meshcat_tools import frame_scene, make_meshcat, write_replay
from gainfield.diagrams.scenario import Scenario, resolve_scenario, scene_scale, validate
from gainfield.systems.view_path_planner import ViewPathPlannerSystem
from gainfield.systems.mission_monitor import MissionMonitor
from gainfield.systems.mission_recorder import MissionRecorder
from gainfield.systems.plan_visualizer import PlanVisualizer
from gainfield.systems.nerf_trainer import NerfTrainer
from gainfield.systems.tsdf_mapper import TsdfMapper


@dataclasses.dataclass
class Mission:
    scenario: Scenario
    scene: Scene
    diagram: object
    stack: object
    mapper: TsdfMapper
    trainer: NerfTrainer | None           # None: the method uses no model (its reconstruction: the fine TSDF)
    planner: ViewPathPlannerSystem
    monitor: MissionMonitor
    recorder: MissionRecorder
    meshcat: object
    view_budget: int
    per_step: list = dataclasses.field(default_factory=list)
    evaluations: dict = dataclasses.field(default_factory=dict)
    # The NeRF's last mesh and its surface figures (gainfield.evaluation.evaluate_nerf's memo):
    # the per-step point after the final training and the final evaluation share them.
    mesh_memo: dict = dataclasses.field(default_factory=dict)


def mission_nerf_config(s: Scenario, scene: Scene, **overrides) -> NerfConfig:
    """The NeRF settings a mission of scenario ``s`` trains with (the scene's defaults, the
    scenario's ``nerf`` fields, then ``overrides``): one place for the mission and the
    benchmarks that retrain its model."""
    n = s.nerf
    fields = dict(seed=s.seed, rays_per_step=n.rays_per_step, resolutions=tuple(n.resolutions),
                  channels=n.channels, uncertainty_rays=n.uncertainty_rays, w_depth=n.w_depth,
                  w_tv=n.w_tv, focus_share=n.focus_share, query_coarse=n.query_coarse,
                  query_surface=n.query_surface, device=s.device)
    return config_for_scene(scene, **{**fields, **overrides})


def build_mission(s: Scenario, meshcat=None) -> Mission:
    """The mission's Diagram for scenario ``s``, resolved first (``resolve_scenario``):
    every value it runs with is in ``Mission.scenario``, nothing is scaled behind it."""
    validate(s)
    scene = load_scene(s.scene, overrides=s.scene_overrides or None, up_axis=s.up_axis or None)
    check_map_memory(scene)
    s = resolve_scenario(s, scene)
    builder = DiagramBuilder()
    stack = builder.AddSystem(MakeFlightStation(s, scene, meshcat))
    camera = stack.camera
    mapper = builder.AddSystem(TsdfMapper(make_volume_factory(scene)))
    mapper.set_name("tsdf_mapper")
    builder.Connect(stack.GetOutputPort("keyframes"), mapper.keyframes_input)

    lo, hi = scene.flight_bounds()
    setup = PlannerSetup(camera=camera, flight_lo=lo, flight_hi=hi,
                         scene_center=np.asarray(scene.config.scene_center, float),
                         planning=scene.config.planning, d_far=scene.config.planning.d_f,
                         indoor=scene.config.kind == "indoor", seed=s.seed, options=s.planner,
                         scene=scene)
    core = make_planner(s.method, setup)
    trainer = None
    if core.uses_model:
        n = s.nerf
        nerf_cfg = mission_nerf_config(s, scene)
        box = field_box(scene)
        trainer = builder.AddSystem(NerfTrainer(lambda: Nerf(*box, nerf_cfg), n.period, n.iterations))
        trainer.set_name("nerf_trainer")
        builder.Connect(stack.GetOutputPort("keyframes"), trainer.keyframes_input)

    budget = s.view_budget
    p0, _ = scene.start_pose()
    planner = builder.AddSystem(ViewPathPlannerSystem(
        core, budget, p0, seed_count=s.planner.seed_views, seed_spread=0.4 * scene.config.planning.l_s,
        indoor=scene.config.kind == "indoor"))
    planner.set_name("view_path_planner")
    builder.Connect(stack.GetOutputPort("state"), planner.state_input)
    builder.Connect(mapper.GetOutputPort("occupancy_map"), planner.map_input)
    if trainer is not None:
        builder.Connect(trainer.GetOutputPort("nerf_field"), planner.nerf_input)
    builder.Connect(stack.GetOutputPort("keyframes"), planner.keyframes_input)
    builder.Connect(stack.GetOutputPort("plan_progress"), planner.progress_input)
    builder.Connect(planner.GetOutputPort("plan"), stack.GetInputPort("plan"))

    monitor = builder.AddSystem(MissionMonitor(scene.clearance,
                                               collision_radius=scene.collision_radius,
                                               view_budget=budget))
    monitor.set_name("mission_monitor")
    builder.Connect(stack.GetOutputPort("state"), monitor.state_input)
    builder.Connect(stack.GetOutputPort("capture_count"), monitor.capture_input)
    builder.Connect(stack.GetOutputPort("plan_progress"), monitor.progress_input)
    builder.Connect(planner.GetOutputPort("plan"), monitor.plan_input)

    recorder = builder.AddSystem(MissionRecorder(period=1.0))
    recorder.set_name("mission_recorder")
    builder.Connect(stack.GetOutputPort("keyframes"), recorder.keyframes_input)
    builder.Connect(planner.GetOutputPort("planner_diagnostics"), recorder.diagnostics_input)
    if meshcat is not None:
        drawer = builder.AddSystem(PlanVisualizer(meshcat, point_size=0.06 * scene_scale(scene)))
        drawer.set_name("plan_visualizer")
        builder.Connect(planner.GetOutputPort("planner_diagnostics"), drawer.diagnostics_input)
        builder.Connect(mapper.GetOutputPort("occupancy_map"), drawer.map_input)
    diagram = builder.Build()
    diagram.set_name("gainfield_mission")
    return Mission(s, scene, diagram, stack, mapper, trainer, planner, monitor, recorder, meshcat, budget)


def _seed_everything(seed: int, threads: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    n = threads or max(1, os.cpu_count() or 1)
    torch.set_num_threads(n)


def prepare_results_folder(out: Path, overwrite: bool = False) -> None:
    """Refuses a results folder that holds anything (a second mission would mix its frames
    with the first's) unless ``overwrite``, which empties it first; a path that is a file
    or cannot be created is an error that names it."""
    import shutil

    from gainfield.config_io import ConfigError

    if out.exists() and not out.is_dir():
        raise ConfigError(f"results folder {out}: is a file, not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise ConfigError(f"results folder {out} is not empty (a previous run?); give another "
                              f"--out, or --overwrite to replace what is there")
        for child in out.iterdir():
            shutil.rmtree(child) if child.is_dir() and not child.is_symlink() else child.unlink()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"results folder {out}: cannot be created ({e.strerror})") from e


def _write_running(out: Path, m: "Mission", stage: str, **extra) -> None:
    """metrics.json while the mission runs: status "running" and the stage reached, so a
    killed run says how far it got."""
    record = {"status": "running", "stage": stage, "scene": m.scene.name, "method": m.scenario.method,
              "seed": m.scenario.seed, "views_captured": len(m.stack.log), **extra,
              "scenario": dataclasses.asdict(m.scenario), "versions": _versions()}
    tmp = out / "metrics.json.tmp"
    tmp.write_text(json.dumps(record, indent=2, default=float))
    tmp.replace(out / "metrics.json")


class _TerminateAsInterrupt:
    """SIGTERM (``timeout``, a scheduler, Ray) handled like Ctrl-C while a mission runs, so
    what it captured is written; only in the main thread, where Python allows handlers."""

    def __enter__(self):
        import signal
        import threading

        self._old = None
        if threading.current_thread() is threading.main_thread():
            def handler(signum, frame):
                raise KeyboardInterrupt

            self._old = signal.signal(signal.SIGTERM, handler)
        return self

    def __exit__(self, *exc):
        import signal

        if self._old is not None:
            signal.signal(signal.SIGTERM, self._old)
        return False


def run_mission(s: Scenario, out: str | Path, live: bool = False, progress: bool = True,
                overwrite: bool = False) -> dict:
    """Runs a mission and writes its results folder; returns the metrics dict.  The
    scenario is validated and the Diagram built before anything is written; a folder that
    holds anything is refused unless ``overwrite``."""
    with _TerminateAsInterrupt():
        return _run_mission(s, Path(out), live, progress, overwrite)


def _run_mission(s: Scenario, out: Path, live: bool, progress: bool, overwrite: bool) -> dict:
    validate(s)  # before the seed reaches numpy (a negative one would raise there)
    _seed_everything(s.seed, s.torch_threads)
    meshcat = make_meshcat(live)
    m = build_mission(s, meshcat)  # validates and loads the scene: bad input writes nothing
    prepare_results_folder(out, overwrite)
    frame_scene(meshcat, m.scene)
    _write_running(out, m, "flight")
    simulator = Simulator(m.diagram)
    context = simulator.get_mutable_context()
    m.stack.set_initial_state(context)
    meshcat.StartRecording(frames_per_second=10.0)
    wall0 = time.perf_counter()
    error = None
    bar = _progress(progress, m.view_budget)

    def on_keyframes(new, t):  # on disk as captured: a killed run keeps them
        for kf in new:
            kf.save(out / "keyframes")
        _write_running(out, m, "flight", simulated_time_s=t)

    def on_steps(steps, t):
        every = max(1, s.evaluation.per_step_every)
        done = m.per_step[-1]["step"] if m.per_step else 0
        if s.evaluation.per_step and steps // every > done // every:
            try:
                m.per_step.append(_step_evaluation(m, steps))
            except Exception as e:  # noqa: BLE001 - a diagnostic must not end the mission
                m.per_step.append({"step": steps, "views": len(m.stack.log),
                                   "error": f"{type(e).__name__}: {e}"})

    def on_tick(captured, steps, t):
        plan = m.planner.GetOutputPort("plan").Eval(m.planner.GetMyContextFromRoot(context))
        bar(captured, t, steps, plan.status)

    m.recorder.set_callbacks(on_keyframes, on_steps, on_tick)
    try:
        simulator.Initialize()
        # The whole flight is one AdvanceTo: the MissionMonitor ends it (collision, budget
        # captured, planner finished); otherwise it runs to the simulated-time limit.
        result = simulator.AdvanceTo(s.sim_time_limit)
        if result.reason() == result.ReturnReason.kReachedTerminationCondition and m.monitor.outcome:
            status = m.monitor.outcome
        else:
            status = "simulated-time limit"
    except KeyboardInterrupt:
        status = "interrupted"
    except Exception as e:  # noqa: BLE001 - a crashed mission keeps what it captured
        status = "error"
        error = "".join(traceback.format_exception(e))
    sim_time = context.get_time()
    flight_wall = time.perf_counter() - wall0
    m.stack.trace.finish(sim_time)
    traj = m.stack.trajectory(context)
    record = _flight_record(out, m, status, error, sim_time, m.recorder.saved, traj)
    final_wall = _train_and_evaluate(out, m, record)
    results = _write_results(out, m, record, flight_wall, final_wall, meshcat, traj)
    if progress:
        print(f"\nmission {m.scene.name} {s.method}: {status}; results in {out}")
    return results


def _progress(enabled: bool, budget: int):
    if not enabled:
        return lambda *a: None
    from tqdm import tqdm

    bar = tqdm(total=budget, unit="view", desc="views captured", dynamic_ncols=True)

    def update(captured, t, steps, status):
        bar.n = min(captured, budget)
        bar.set_postfix_str(f"t_sim={t:.0f}s steps={steps} {status[:24]}")
        bar.refresh()

    return update


def _evaluation(m: Mission, subset: int = 0):
    """The mission's evaluation protocol (gainfield.evaluation), built once: the test
    views' ground truth and the surface samples; ``subset`` views for the per-step curve
    share the final evaluation's surface samples."""
    from gainfield.evaluation import Evaluation

    ev = m.scenario.evaluation
    key = ("per_step", subset) if subset else ("final", ev.test_views)
    if key not in m.evaluations:
        surface = next(iter(m.evaluations.values())).surface if m.evaluations else None
        m.evaluations[key] = Evaluation(m.scene, m.stack.camera, points=ev.points,
                                        subset=subset or ev.test_views, surface=surface,
                                        pixels=ev.per_step_pixels if subset else 0)
    return m.evaluations[key]


def _mesh_resolution(m: Mission) -> float:
    return m.scenario.evaluation.mesh_resolution  # resolved: l_res / 5 unless the scenario set it


def _step_evaluation(m: Mission, step: int, mesh_colour: bool = False) -> dict:
    """Quality after a planning step: the final protocol on a fixed subset of the test
    views (same resolution, same surface samples), so each point estimates the final
    figure with the standard error it states. Its mesh is grey (the same surface, sooner)
    unless ``mesh_colour``: the last point's is the final evaluation's, shared."""
    from gainfield.evaluation import evaluate_fine_tsdf, evaluate_nerf

    t = time.perf_counter()
    ev = _evaluation(m, subset=m.scenario.evaluation.per_step_views)
    if m.trainer is None:   # the reconstruction is the fine TSDF of the keyframes so far
        rec, _ = evaluate_fine_tsdf(ev, m.stack.log.keyframes)
    else:
        rec, _ = evaluate_nerf(ev, m.trainer.nerf, m.mapper.volume, m.stack.log.keyframes,
                               m.scenario.evaluation.mesh_method, _mesh_resolution(m), memo=m.mesh_memo,
                               mesh_colour=mesh_colour)
    return {"step": step, "views": len(m.stack.log),
            "nerf_iterations": m.trainer.nerf.iteration if m.trainer is not None else 0,
            "psnr": rec["psnr"], "psnr_sem": rec["psnr_sem"], "ssim": rec["ssim"],
            "completion_ratio": rec["completion_ratio"], "accuracy_cm": rec["accuracy_cm"],
            "completion_cm": rec["completion_cm"], "views_evaluated": rec["views_evaluated"],
            "wall_s": time.perf_counter() - t}


def _evaluate(m: Mission, out: Path) -> dict:
    """The final evaluation (gainfield.evaluation.evaluate_reconstruction)."""
    from gainfield.evaluation import evaluate_reconstruction

    s = m.scenario
    subset = _evaluation(m, subset=s.evaluation.per_step_views).view_ids if s.evaluation.per_step_views else ()
    return evaluate_reconstruction(_evaluation(m), m.trainer.nerf if m.trainer is not None else None,
                                   m.mapper.volume, m.stack.log.keyframes,
                                   s.evaluation.mesh_method, _mesh_resolution(m), out=out,
                                   images_saved=s.evaluation.images_saved,
                                   subset_ids=subset, fine_tsdf=s.evaluation.fine_tsdf, memo=m.mesh_memo)


def _flight_record(out: Path, m: Mission, status: str, error, sim_time: float,
                   saved_keyframes: int, traj: np.ndarray) -> dict:
    """Stage 1 after the flight: the keyframes not saved yet, the trajectory, and the flight's
    record in metrics.json (status "running" while the final stage runs)."""
    s = m.scenario
    for kf in m.stack.log.keyframes[saved_keyframes:]:
        kf.save(out / "keyframes")
    np.savetxt(out / "trajectory.csv", traj, delimiter=",", header="t,x,y,z", comments="", fmt="%.5f")
    steps = [{"status": r.status, **{k: round(v, 4) for k, v in r.timing.items()},
              "N_query": r.n_query, "expansions": r.expansions,
              "path_length": r.path_length(), "views": len(r.views),
              "goal": r.goal.position.tolist() if r.goal else None, **r.extra} for r in m.planner.results]
    result = {"status": status, "scene": m.scene.name, "per_step_quality": m.per_step, "method": s.method, "seed": s.seed,
              "views_captured": len(m.stack.log), "views_missed": len(m.stack.log.missed),
              "view_budget": m.view_budget, "simulated_time_s": sim_time,
              "path_length_m": float(np.sum(np.linalg.norm(np.diff(traj[:, 1:], axis=0), axis=1)))
              if len(traj) > 1 else 0.0,
              "min_clearance_m": m.monitor.min_clearance, "collision": m.monitor.collision,
              "steps": steps, "T_GP_s": t_gp(m.planner.results),
              "T_SP_mean_s": float(np.mean([r.timing["T_SP"] for r in m.planner.results
                                            if "T_SP" in r.timing])) if any("T_SP" in r.timing for r in
                                                                            m.planner.results) else None,
              "planned_path_length_m": float(sum(r.path_length() for r in m.planner.results)),
              "views_per_step_mean": float(np.mean([len(r.views) for r in m.planner.results])) if steps else None,
              "reconstruction": "nerf" if m.trainer is not None else "fine_tsdf",
              "nerf_iterations": m.trainer.nerf.iteration if m.trainer is not None else 0,
              "nerf_skipped_steps": m.trainer.nerf.skipped_steps if m.trainer is not None else 0,
              "tsdf_integration_ms_mean": float(np.mean(m.mapper.integration_ms)) if m.mapper.integration_ms else None,
              "error": error, "scenario": dataclasses.asdict(s),
              "versions": _versions()}
    # While the final training and evaluation run, metrics.json says so (a kill then leaves
    # "running" with its stage and the flight's status, not a finished-looking record).
    (out / "metrics.json").write_text(json.dumps({**result, "status": "running",
                                                  "stage": "final training and evaluation",
                                                  "flight_status": status}, indent=2, default=float))
    result["interrupted"] = status == "interrupted"
    # The flight loop's wall time includes the NeRF training and the per-step evaluation
    # done during it (listed apart, not added again to the total).
    result["in_flight_s"] = {
        "nerf_training_in_flight_s": m.trainer.train_seconds if m.trainer is not None else 0.0,
        "per_step_evaluation_in_flight_s": float(sum(p.get("wall_s", 0.0) for p in m.per_step)),
        "planning_in_flight_s": t_gp(m.planner.results)}
    return result


def t_gp(results) -> float:
    """T_GP: the wall time of every planning step (each ``plan`` call, less the time of its
    diagnostics, which are not planning), summed."""
    return float(sum(r.timing.get("T_plan", 0.0) for r in results))


def _train_and_evaluate(out: Path, m: Mission, result: dict) -> dict:
    """Stage 2: the final training (``_final_training``) and evaluation; wall times by part.
    An interrupted or failed flight skips it (what it captured is written, and the stored
    run can be trained on and scored later: ``gainfield evaluate``); a second Ctrl-C here
    keeps everything written so far."""
    s = m.scenario
    wall = {}
    if m.stack.log.keyframes and result["status"] not in ("error", "interrupted"):
        try:
            wall["final_training_s"] = _final_training(m)
            t = time.perf_counter()
            try:
                if s.evaluation.per_step:
                    m.per_step.append({**_step_evaluation(m, len(m.planner.results), mesh_colour=True),
                                       "after_final_training": True})
                result["evaluation"] = _evaluate(m, out)
            except Exception as e:  # noqa: BLE001 - keep what was written
                result["evaluation_error"] = "".join(traceback.format_exception(e))
            wall["evaluation_s"] = time.perf_counter() - t
        except KeyboardInterrupt:
            result["interrupted"] = True
            result["evaluation_error"] = "interrupted (Ctrl-C) during the final training or evaluation"
    return wall


def _write_results(out: Path, m: Mission, result: dict, flight_wall: float, final_wall: dict,
                   meshcat, traj: np.ndarray) -> dict:
    """Stage 3: wall times, the NeRF, the plots, the replay and the final metrics.json."""
    wall = {"flight_loop_s": flight_wall, **final_wall}
    result["wall_time_total_s"] = float(sum(wall.values()))
    result["wall_time_s"] = {**wall, **result.pop("in_flight_s")}
    if m.trainer is not None and m.trainer.nerf.keyframes:
        m.trainer.nerf.save(out / "nerf")
        import shutil

        shutil.rmtree(out / "nerf" / "keyframes", ignore_errors=True)  # already in keyframes/
    try:
        from gainfield.diagrams.plots import write_plots

        write_plots(out, m, traj)
    except Exception as e:  # noqa: BLE001
        result["plot_error"] = str(e)
    write_replay(meshcat, out / "replay.html")
    (out / "metrics.json").write_text(json.dumps(result, indent=2, default=float))
    return result


def _final_training(m: Mission) -> float:
    """After the flight: the keyframes captured since the trainer's and the mapper's last
    scheduled update (the last views: the flight ends within 50 ms of the last capture)
    are added to the NeRF and fused into the map, then the NeRF trains
    ``nerf.final_iterations`` more steps, its learning rates decaying to
    ``nerf.final_lr_end`` times their base over the last ``nerf.final_lr_decay_fraction``
    of them.  Returns its wall time."""
    t = time.perf_counter()
    m.mapper.fuse(m.stack.log)
    if m.trainer is not None:
        m.trainer.ingest(m.stack.log)
        n = m.scenario.nerf
        m.trainer.train_now(n.final_iterations, n.final_lr_end, n.final_lr_decay_fraction)
    return time.perf_counter() - t


def _versions() -> dict:
    from importlib.metadata import version

    return {"gainfield": __version__, "python": platform.python_version(),
            "drake": version("drake"), "torch": torch.__version__,
            "numpy": np.__version__, "machine": platform.machine(), "cpus": os.cpu_count()}
