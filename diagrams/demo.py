"""The demo flight: fly a ring of views around (or inside) a scene and capture RGB-D.

No planner: the plan is a fixed ring of views, which exercises everything the
closed-loop mission uses below the planner (plant, gimbal camera, renderer, noise,
tracker, capture, Meshcat).  Writes the keyframes (PNG + arrays), the flown trajectory,
a summary and a self-contained Meshcat HTML replay.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource
from pydrake.common.value import AbstractValue

from gainfield.control import TrackerConfig
from gainfield.control import Waypoint
from gainfield.plan import Plan, circle_views, views_to_plan
from gainfield.scene import Scene, load_scene
from gainfield.diagrams.flight import FlightStation
from gainfield.diagrams.meshcat_tools import frame_scene, make_meshcat, write_replay
from gainfield.systems.trajectory_tracker import plan_done


def ring_plan(scene: Scene, count: int):
    """A ring of views: around the centre looking in (object scenes), or inside the room
    looking out (indoor scenes)."""
    center = np.array(scene.config.scene_center, float)
    p0, yaw0 = scene.start_pose()
    if scene.config.kind == "indoor":
        radius = 0.25 * float(np.min(scene.flight_bounds()[1][:2] - scene.flight_bounds()[0][:2]))
        views = []
        for k in range(count):
            a = yaw0 + 2 * math.pi * k / count
            p = np.array([center[0] + radius * math.cos(a), center[1] + radius * math.sin(a), p0[2]])
            views.append((p, a, 0.0))
        return views_to_plan(1, views)
    radius = float(np.linalg.norm(p0[:2] - center[:2]))
    start_angle = math.atan2(p0[1] - center[1], p0[0] - center[0])
    # Fly along the ring, not across it: pass points every <= 30 degrees between views
    # (a chord of 30 degrees dips 3.4% of the radius inside the ring).
    per_view = max(1, math.ceil(360.0 / count / 30.0))
    ring = circle_views(center, radius, p0[2], count * per_view, start_angle)
    waypoints = [Waypoint(p, yaw, pitch, view=(k % per_view == 0))
                 for k, (p, yaw, pitch) in enumerate(ring)]
    return Plan(1, waypoints)


def scaled_limits(scene: Scene) -> TrackerConfig:
    """The scene's tracker limits (scenario.scene_motion_defaults, as a mission flies it)."""
    from gainfield.diagrams.scenario import scene_motion_defaults

    d = scene_motion_defaults(scene)
    return TrackerConfig(max_speed=d["tracker.max_speed"], max_acceleration=d["tracker.max_acceleration"])


def run_demo(scene_name: str = "cabin", out: str | Path = "runs/demo", views: int = 8,
             seed: int = 0, image_scale: float = 1.0, live: bool = False,
             time_limit: float | None = None, progress: bool = True) -> dict:
    from gainfield.config_io import ConfigError

    if views < 1:
        raise ConfigError(f"demo: --views must be >= 1, got {views}")
    if not 0 < image_scale <= 1:
        raise ConfigError(f"demo: --image-scale must be in (0, 1], got {image_scale}")
    if seed < 0:
        raise ConfigError(f"demo: --seed must be >= 0, got {seed}")
    scene = load_scene(scene_name)  # a bad scene: nothing written
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"results folder {out}: is a file, not a folder")
    out.mkdir(parents=True, exist_ok=True)
    camera = scene.camera_model().scaled(image_scale) if image_scale != 1.0 else None
    meshcat = make_meshcat(live)
    frame_scene(meshcat, scene)
    builder = DiagramBuilder()
    limits = scaled_limits(scene)
    from gainfield.systems.capture import CaptureConfig

    from gainfield.diagrams.scenario import scene_motion_defaults

    d = scene_motion_defaults(scene)
    stack = builder.AddSystem(FlightStation(scene, camera=camera, seed=seed, limits=limits,
                                            tolerance=CaptureConfig(position=d["capture.position"],
                                                                       speed=d["capture.speed"]),
                                            meshcat=meshcat, recording=True))
    plan = ring_plan(scene, views)
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(plan)))
    source.set_name("ring_plan")
    builder.Connect(source.get_output_port(0), stack.GetInputPort("plan"))
    diagram = builder.Build()

    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    stack.set_initial_state(context)
    meshcat.StartRecording(frames_per_second=20.0)
    simulator.Initialize()
    limit = time_limit if time_limit is not None else 30.0 + 15.0 * views * max(1.0, limits.max_speed)
    wall0 = time.perf_counter()
    progress_port = stack.GetOutputPort("plan_progress")
    try:
        while context.get_time() < limit:
            simulator.AdvanceTo(context.get_time() + 0.5)
            done = plan_done(progress_port.Eval(stack.GetMyContextFromRoot(context)))
            if progress:
                print(f"\rdemo {scene.name}: t = {context.get_time():5.1f} s, "
                      f"views {len(stack.log)}/{plan.num_views}", end="", flush=True)
            if done:
                break
    finally:
        if progress:
            print()
        stack.trace.finish(context.get_time())
        summary = _write_results(out, scene, stack, meshcat, context.get_time(),
                                 time.perf_counter() - wall0, plan.num_views, stack.trajectory(context))
    return summary


def _write_results(out: Path, scene: Scene, stack, meshcat, sim_time: float, wall: float,
                   planned: int, traj: np.ndarray) -> dict:
    for kf in stack.log.keyframes:
        kf.save(out / "keyframes")
    np.savetxt(out / "trajectory.csv", traj, delimiter=",", header="t,x,y,z", comments="",
               fmt="%.5f")
    replay = write_replay(meshcat, out / "replay.html")
    summary = {"scene": scene.name, "views_planned": planned, "views_captured": len(stack.log),
               "views_missed": len(stack.log.missed), "simulated_time_s": round(sim_time, 3),
               "wall_time_s": round(wall, 2),
               "path_length_m": float(np.sum(np.linalg.norm(np.diff(traj[:, 1:], axis=0), axis=1)))
               if len(traj) > 1 else 0.0,
               "replay": str(replay), "keyframes": str(out / "keyframes")}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
