"""The planner interface from outside: a user's planner (random free views) added through
gainfield.planning and flown from the CLI with --method module:Class, and tiny missions of
the volumetric baselines AEP and IPP, whose reconstruction is the fine TSDF."""

import json
import math
import textwrap

import pytest

from gainfield.diagrams.cli import main
from gainfield.diagrams.mission import run_mission
from gainfield.planning import METHODS, MethodError, check_method

from test_mission import tiny_scenario, write_tiny_scenario

USER_PLANNER = '''
import numpy as np

from gainfield.camera import look_at
from gainfield.planning import StepResult, View, ViewPathPlanner


class RandomFreeViews(ViewPathPlanner):
    """A view at a random free point within 1 m, reachable in a straight line."""

    uses_model = False
    calls = 0

    def plan(self, request):
        RandomFreeViews.calls += 1
        rng = np.random.default_rng(self.setup.seed + request.step)
        vol, p = request.occupancy, request.position
        for _ in range(200):
            q = np.clip(p + rng.uniform(-1, 1, 3), self.setup.flight_lo, self.setup.flight_hi)
            if self.free_segment(vol, p, q):
                view = View(q, *look_at(q, self.setup.scene_center))
                return StepResult("ok", np.array([p, q]), [view], goal=view, reached_goal=True,
                                  extra={"keyframes_seen": len(request.keyframes)})
        return StepResult("no free view", np.array([p]), [])


class NotAPlanner:
    pass
'''


def test_the_built_in_methods_are_tables_one_and_two():
    assert sorted(METHODS) == ["AEP", "IPP", "V1", "V2", "V3", "V4", "V5", "V6"]
    with pytest.raises(MethodError, match="not one of"):
        check_method("V7")


def test_a_users_planner_flies_a_mission_from_the_cli(tmp_path, monkeypatch, capsys):
    (tmp_path / "my_planners.py").write_text(textwrap.dedent(USER_PLANNER))
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(MethodError, match="not a subclass of gainfield.planning.ViewPathPlanner"):
        check_method("my_planners:NotAPlanner")
    with pytest.raises(MethodError, match="has no 'Missing'"):
        check_method("my_planners:Missing")
    scenario = write_tiny_scenario(tmp_path)
    out = tmp_path / "run"
    rc = main(["mission", "--scenario", str(scenario), "--method", "my_planners:RandomFreeViews",
               "--out", str(out), "--no-progress"])
    assert rc == 0
    r = json.loads((out / "metrics.json").read_text())
    assert r["status"] == "view budget captured" and r["views_captured"] == 7
    assert r["method"] == "my_planners:RandomFreeViews" and r["reconstruction"] == "fine_tsdf"
    import my_planners

    assert my_planners.RandomFreeViews.calls == len(r["steps"]) == 2   # 5 seed views + 2 steps
    # each step saw the keyframes captured before it, as the interface promises
    assert [s["keyframes_seen"] for s in r["steps"]] == [5, 6]
    assert r["nerf_iterations"] == 0 and not (out / "nerf").exists()
    ev = r["evaluation"]
    assert ev["reconstruction"] == "fine_tsdf" and math.isfinite(ev["psnr"])
    assert "fine_tsdf" not in ev   # the reconstruction itself, not a reference beside it
    assert r["T_GP_s"] > 0 and r["planned_path_length_m"] > 0
    # --variant is the old name of --method
    rc = main(["mission", "--scenario", str(scenario), "--variant", "V9", "--out", str(tmp_path / "x"),
               "--no-progress"])
    assert rc == 2 and "method 'V9'" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["AEP", "IPP"])
def test_each_volumetric_baseline_flies_a_tiny_mission(method, tmp_path):
    r = run_mission(tiny_scenario(method=method), tmp_path, progress=False)
    assert r["status"] in ("view budget captured", "planner finished: done: no frontiers left: "
                                                   "exploration done"), r.get("error")
    assert r["views_captured"] >= 6 and r["collision"] is None
    assert r["path_length_m"] > 0.5 and r["reconstruction"] == "fine_tsdf"
    ev = r["evaluation"]
    assert math.isfinite(ev["psnr"]) and ev["surface"]["triangles"] > 0
    assert all(s["views"] == 1 for s in r["steps"] if s["status"].startswith("ok"))
    # a stored run re-scores to the same figures (its reconstruction rebuilt from the keyframes)
    from gainfield.diagrams.evaluate import rescore

    again = rescore(tmp_path, fine_tsdf=False)
    assert again["reconstruction"] == "fine_tsdf"
    assert again["psnr"] == pytest.approx(ev["psnr"], abs=1e-6)
    assert again["completion_ratio"] == pytest.approx(ev["completion_ratio"], abs=1e-6)
