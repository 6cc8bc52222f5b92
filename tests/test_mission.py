"""Closed-loop mission on a tiny scene, tracker accuracy, scenario errors."""

import json
import math

import numpy as np
import trimesh
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from gainfield.config_io import ConfigError
from gainfield.control import TrackerConfig, Waypoint
from gainfield.plan import Plan
from gainfield.diagrams.flight import FlightStation
from gainfield.diagrams.mission import run_mission
from gainfield.diagrams.scenario import Scenario, load_scenario


def tiny_scenario(**kw) -> Scenario:
    # device and threads pinned: the determinism test compares floats exactly
    s = Scenario(scene="cabin", method="V6", seed=0, view_budget=7, image_scale=0.1,
                 sim_time_limit=120.0, device="cpu", torch_threads=2)
    s.nerf.iterations = 4
    s.nerf.final_iterations = 20
    s.nerf.rays_per_step = 256
    s.nerf.resolutions = [32, 64]
    s.nerf.uncertainty_rays = 64
    s.planner.n_loc = 16
    s.planner.uncertainty_rays = 32
    s.planner.filter_rays = 32
    s.planner.mlp_epochs = 30
    s.planner.seed_views = 5
    s.evaluation.test_views = 3
    s.evaluation.points = 5000
    s.evaluation.per_step_views = 2
    s.evaluation.mesh_resolution = 0.1
    s.evaluation.images_saved = 1
    for k, v in kw.items():
        setattr(s, k, v)
    return s


def write_tiny_scenario(folder, **changes):
    """tiny_scenario() as a YAML file (dotted field names in ``changes``), for the CLI and
    the benchmark grid."""
    import dataclasses

    import yaml

    from gainfield.diagrams.scenario import set_field

    s = tiny_scenario()
    for k, v in changes.items():
        set_field(s, k, v)
    path = folder / "tiny_scenario.yaml"
    path.write_text(yaml.safe_dump(dataclasses.asdict(s)))
    return path


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    import torch

    threads = torch.get_num_threads()
    a = tmp_path_factory.mktemp("mission_a")
    b = tmp_path_factory.mktemp("mission_b")
    try:
        return (run_mission(tiny_scenario(), a, progress=False), a,
                run_mission(tiny_scenario(), b, progress=False), b)
    finally:
        torch.set_num_threads(threads)  # the mission sets it; later tests must not inherit it


def test_tiny_mission_completes_and_writes_every_result(two_runs, cabin):
    result, out, _, _ = two_runs
    assert result["status"] == "view budget captured", result.get("error")
    assert result["views_captured"] == 7 and result["views_missed"] == 0
    assert len(result["steps"]) >= 1
    for name in ("metrics.json", "trajectory.csv", "replay.html", "trajectory_top.png",
                 "quality_per_step.png", "nerf/nerf.pt"):
        assert (out / name).exists(), name
    assert len(list((out / "keyframes").glob("rgb_*.png"))) == 7
    assert list((out / "heldout").glob("*.png"))
    ev = result["evaluation"]
    # the protocol: fixed test views (3 evenly spread here), finite figures with spread
    assert ev["views_evaluated"] == 3 and ev["images"]["psnr"]["count"] == 3
    assert 8.0 < ev["psnr"] < 40.0 and ev["psnr_std"] >= 0.0
    assert 0.0 < ev["ssim"] <= 1.0 and math.isfinite(ev["depth_l1_cm"])
    assert math.isfinite(ev["accuracy_cm"]) and math.isfinite(ev["completion_cm"])
    assert 0.0 <= ev["completion_ratio"] <= ev["ceiling"]["completion_ratio"] + 0.05
    assert ev["ceiling"]["accuracy_cm"] > 0.0 and 0.0 < ev["seen_fraction"] <= 1.0
    assert "fine_tsdf" in ev and "error" not in ev["fine_tsdf"], ev.get("fine_tsdf")
    assert ev["fine_tsdf"]["frames"] == 7 and math.isfinite(ev["fine_tsdf"]["accuracy_cm"])
    mesh = trimesh.load(out / "mesh.ply")
    assert len(mesh.faces) > 100 and np.all(np.isfinite(mesh.vertices))
    assert (out / "fine_tsdf_mesh.ply").exists()
    # the per-step curve ends with a point after the final training, on the same views
    last = result["per_step_quality"][-1]
    assert last.get("after_final_training")
    # same protocol: on the same views and model the curve's last point is the final figure
    # (the tiny camera has fewer pixels than per_step_pixels, so both score whole images)
    assert last["psnr"] == pytest.approx(ev["psnr_per_step_subset"], abs=1e-9)
    # the scenario recorded is what ran: every derived value written out
    assert m_planner_rays(out) == result["scenario"]["planner"]["uncertainty_rays"]
    ran = result["scenario"]
    assert ran["view_budget"] == 7 and ran["device"] == "cpu" and ran["depth_noise"]
    assert ran["tracker"]["max_speed"] == 1.0 and ran["capture"]["position"] == pytest.approx(0.1)
    assert ran["evaluation"]["mesh_resolution"] == 0.1 and ran["torch_threads"] == 2
    # Clear of the surfaces along the whole flight, not only at waypoints.
    traj = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert np.min(cabin.distance_to_surface(traj[:, 1:])) > 0.3
    assert result["min_clearance_m"] > 0.3 and result["collision"] is None
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["scenario"]["method"] == "V6" and "drake" in saved["versions"]
    # planning happens inside the flight loop: its measured time cannot exceed the loop's
    assert 0.0 < result["T_GP_s"] <= result["wall_time_s"]["flight_loop_s"]
    assert result["wall_time_s"]["planning_in_flight_s"] == pytest.approx(result["T_GP_s"])


def test_one_seed_gives_the_same_mission_twice(two_runs):
    a, _, b, _ = two_runs
    keys = ("views_captured", "path_length_m", "simulated_time_s", "min_clearance_m", "nerf_iterations")
    assert {k: a[k] for k in keys} == {k: b[k] for k in keys}
    for k in ("psnr", "ssim", "accuracy_cm", "completion_cm", "completion_ratio"):
        assert a["evaluation"][k] == b["evaluation"][k], k
    assert [s["goal"] for s in a["steps"]] == [s["goal"] for s in b["steps"]]


def m_planner_rays(out) -> int:
    """The planner's ray count as the stored scenario rebuilds it (what the mission ran)."""
    from gainfield.diagrams.mission import build_mission
    from gainfield.diagrams.evaluate import _scenario_of
    from gainfield.diagrams.scenario import Scenario

    s, dropped = _scenario_of(Scenario, json.loads((out / "metrics.json").read_text())["scenario"])
    assert not dropped
    return build_mission(s).planner.planner.cfg.uncertainty_rays


def _track(plan: Plan, t_end: float, limits=TrackerConfig()):
    from gainfield.scene import load_scene

    scene = load_scene("cabin")
    builder = DiagramBuilder()
    stack = builder.AddSystem(FlightStation(scene, camera=scene.camera_model().scaled(0.05), limits=limits))
    src = builder.AddSystem(ConstantValueSource(AbstractValue.Make(plan)))
    builder.Connect(src.get_output_port(0), stack.GetInputPort("plan"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    stack.set_initial_state(ctx)
    sim.Initialize()
    samples = []
    tracker_ctx = stack.tracker.GetMyContextFromRoot(ctx)
    while ctx.get_time() < t_end:
        sim.AdvanceTo(ctx.get_time() + 0.02)
        x = stack.plant.GetMyContextFromRoot(ctx).get_continuous_state_vector().CopyToVector()
        ts = tracker_ctx.get_abstract_state(0).get_value()
        ref = ts.leg.sample(ctx.get_time())
        samples.append((ctx.get_time(), x.copy(), ref[0].copy()))
    return scene, samples


def test_tracker_follows_a_1m_step_with_bounded_overshoot():
    from gainfield.scene import load_scene

    p0, yaw0 = load_scene("cabin").start_pose()
    goal = p0 + np.array([0.0, 1.0, 0.0])
    plan = Plan(1, [Waypoint(goal, yaw0, 0.0, view=False)])
    _, samples = _track(plan, 8.0, TrackerConfig(max_speed=2.0, max_acceleration=2.0))
    y = np.array([s[1][1] for s in samples]) - p0[1]
    assert y.max() < 1.05, "overshoot under 5 cm"
    assert abs(y[-1] - 1.0) < 0.01, "settles on the step"
    z = np.array([s[1][2] for s in samples]) - p0[2]
    assert np.max(np.abs(z)) < 0.05, "holds altitude"


def test_tracker_follows_a_1mps_line_within_5cm_rms():
    from gainfield.scene import load_scene

    p0, yaw0 = load_scene("cabin").start_pose()
    goal = p0 + np.array([0.0, 4.0, 0.0])
    plan = Plan(1, [Waypoint(goal, yaw0, 0.0, view=False)])
    _, samples = _track(plan, 9.0, TrackerConfig(max_speed=1.0, max_acceleration=1.0))
    err = np.array([np.linalg.norm(s[1][:3] - s[2]) for s in samples])
    speeds = np.array([np.linalg.norm(s[1][6:9]) for s in samples])
    assert speeds.max() == pytest.approx(1.0, abs=0.1), "the leg reaches 1 m/s"
    assert math.sqrt(np.mean(err**2)) < 0.05


def test_bad_scenario_names_the_field(tmp_path):
    bad = tmp_path / "s.yaml"
    bad.write_text("variant: V6\nnerf: {iteratons: 3}\n")
    with pytest.raises(ConfigError, match=r"s.yaml.*iteratons"):
        load_scenario(bad)
    bad.write_text("seed: zero\n")
    with pytest.raises(ConfigError, match=r"s.yaml: field 'seed'"):
        load_scenario(bad)
    bad.write_text("variant: V9\n")   # the old name of 'method' still reads, and is checked
    with pytest.raises(ConfigError, match=r"field 'method': method 'V9' is not one of"):
        run_mission(load_scenario(bad), tmp_path / "out", progress=False)
    bad.write_text("variant: V3\nmethod: V4\n")
    with pytest.raises(ConfigError, match=r"'variant' and 'method' are the same field"):
        load_scenario(bad)
    assert load_scenario(None, text="{variant: V2}").method == "V2"
    bad.write_text("method: no_such_module:Planner\n")
    with pytest.raises(ConfigError, match=r"cannot import module 'no_such_module'"):
        run_mission(load_scenario(bad), tmp_path / "out2", progress=False)


def test_a_crashed_mission_keeps_what_it_captured(tmp_path, monkeypatch):
    from gainfield.planner import GainFieldPlanner

    def broken(self, vol, nerf, p_s):
        raise RuntimeError("planner exploded")

    monkeypatch.setattr(GainFieldPlanner, "plan_step", broken)
    result = run_mission(tiny_scenario(), tmp_path, progress=False)
    assert result["status"] == "error" and "planner exploded" in result["error"]
    assert result["views_captured"] == 5, "the seed views were captured before the crash"
    assert len(list((tmp_path / "keyframes").glob("rgb_*.png"))) == 5
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["status"] == "error" and (tmp_path / "trajectory.csv").exists()
    assert (tmp_path / "replay.html").exists()


def test_evaluate_rescores_a_stored_mission_to_the_same_figures(two_runs, tmp_path):
    """`gainfield evaluate` rebuilds the coarse map from the stored keyframes and loads the
    stored NeRF: on the same protocol it reads what the mission reported; a folder that is no
    mission is an error that says what is missing (rc 2)."""
    from gainfield.diagrams.cli import main

    result, out, _, _ = two_runs
    assert main(["evaluate", str(out), "--out", str(tmp_path)]) == 0
    again = json.loads((tmp_path / "evaluation.json").read_text())
    ev = result["evaluation"]
    for k in ("psnr", "ssim", "depth_l1_cm", "accuracy_cm", "completion_cm", "completion_ratio",
              "seen_fraction"):
        assert again[k] == pytest.approx(ev[k], rel=1e-6, abs=1e-9), k
    assert again["views_evaluated"] == ev["views_evaluated"] and not again["scenario_fields_ignored"]
    # the validation split (for comparing settings) goes to its own file, the test figures stay
    assert main(["evaluate", str(out), "--out", str(tmp_path), "--split", "validation",
                 "--test-views", "3", "--no-fine-tsdf"]) == 0
    val = json.loads((tmp_path / "evaluation_validation.json").read_text())
    assert val["protocol"]["split"] == "validation" and val["views_evaluated"] == 3
    assert json.loads((tmp_path / "evaluation.json").read_text()) == again
    assert main(["evaluate", str(tmp_path)]) == 2


# Measured at seed 0 on 2 cores (benchmarks' machine), 12 views of --quick: path 16.0 /
# 5.7 / 155 m, C.R. at two mesh voxels 0.53 / 0.23 / 0.20.  Floors at ~2/3 of that: a
# vehicle that stays in one quadrant or a mesh that comes out empty (the childroom's
# iso-surface once gave C.R. 0.005) fails, run-to-run numerics across machines do not.
# The cabin's flight changed when the planner's events were moved 10 ms off the map's and
# the NeRF's ticks (path 16.4 m, 7 steps, C.R. 0.335 instead of 16.0 m, 6 steps, 0.51-0.53
# for the same seed): 12 views at 100 x 100 vary that much with the flight, so its floor
# is 3/4 of the lower of the two measured flights.
QUICK_FLOORS = {"cabin": (8.0, 0.25), "childroom": (3.0, 0.15), "alexander": (80.0, 0.12)}
# Ground-truth points of that coverage check.  The childroom's floor was measured when the box
# cut dropped its walls (they lie on its evaluation box): its 20k points went to 39 of its
# 183 m^2, 93k points over the whole room.  Scored at 20k over the whole room (a sample every
# ~10 cm, twice the threshold) the same kind of mesh reads half, so it keeps the density its
# floor was measured at; the cabin's and alexander's cut was right all along.
QUICK_POINTS = {"cabin": 20_000, "childroom": 93_000, "alexander": 20_000}


@pytest.mark.parametrize("name", sorted(QUICK_FLOORS))
def test_quick_mission_of_each_shipped_scene_moves_and_covers_it(name, tmp_path):
    """A --quick mission (12 views) of every shipped scene: the budget is captured, at
    most one step ends unreachable, the vehicle flies at least the floor's path without
    touching anything, and the NeRF's mesh lies within two of its voxels of the ground
    truth over at least the floor's share of it (at 100 x 100 a pixel is ~4 cm at the
    cabin's 3.5 m, so the paper's 1 cm C.R. cannot measure coverage here)."""
    from gainfield.diagrams.scenario import make_quick
    from gainfield.metrics import SurfaceEvaluator
    from gainfield.scene import load_scene

    s = make_quick(Scenario(scene=name, method="V6", seed=0, view_budget=12, device="cpu",
                            torch_threads=2))
    s.evaluation.per_step = False
    s.evaluation.fine_tsdf = False
    r = run_mission(s, tmp_path, progress=False)
    min_path, min_coverage = QUICK_FLOORS[name]
    assert r["status"] == "view budget captured", r.get("error")
    assert r["views_captured"] == 12 and r["collision"] is None
    assert sum(step["status"].startswith("goal unreachable") for step in r["steps"]) <= 1
    assert r["path_length_m"] >= min_path, r["path_length_m"]
    ev = r["evaluation"]
    assert "surface_error" not in ev and math.isfinite(ev["accuracy_cm"])
    scene = load_scene(name)
    threshold = max(scene.config.completion_threshold, 2 * ev["mesh_voxel_m"])
    # over the whole surface in the box, as the floors were measured (before the protocol's
    # observable surface, which reads higher)
    coverage = SurfaceEvaluator(scene, count=QUICK_POINTS[name], seed=0, threshold=threshold,
                                observable=False).score(trimesh.load(tmp_path / "mesh.ply")).completion_ratio
    print(f"{name}: path {r['path_length_m']:.1f} m, coverage {coverage:.3f} at {100 * threshold:.1f} cm")
    assert coverage >= min_coverage, (coverage, threshold)
