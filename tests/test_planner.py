"""Gain-field planner on hand-built maps: A*, RRT, sampling, g_phi, variants."""

import dataclasses
import math

import numpy as np
import pytest

from gainfield.camera import CameraModel
from gainfield.planner import (VARIANTS, GainFieldPlanner, PlannerConfig, depth_weight,
                               fit_gain_field, informative_astar, informative_rrt)
from gainfield.tsdf import TsdfVolume


def hand_map(occupied=None, lo=(-3, -3, 0), hi=(3, 3, 3), voxel=0.1):
    """A fully observed map; ``occupied(points) -> bool`` marks obstacles."""
    vol = TsdfVolume(lo, hi, voxel, truncation=0.3)
    vol.count[:] = 1
    if occupied is not None:
        idx = np.argwhere(np.ones(tuple(vol.dims), bool))
        occ = occupied(vol.centers(idx)).reshape(tuple(vol.dims))
        vol.tsdf[occ] = -1.0
        vol.weight[occ] = 1.0
    vol.version += 1
    return vol


def cfg(**kw):
    base = dict(l_step=0.2, inflation=0.2, goal_tolerance=0.1, lambda_rank=1.5, lambda_gain=0.5)
    base.update(kw)
    return PlannerConfig(**base)


def lattice_shortest(delta, step):
    a = np.sort(np.abs(np.rint(np.asarray(delta) / step)))
    return step * (math.sqrt(3) * a[0] + math.sqrt(2) * (a[1] - a[0]) + (a[2] - a[1]))


LO, HI = np.array([-3, -3, 0.0]), np.array([3, 3, 3.0])


@pytest.mark.parametrize("lambda_rank", [1.0, 1.5])
def test_astar_in_empty_space_is_lattice_shortest(lambda_rank):
    vol = hand_map()
    p_s, p_g = np.array([-2.0, -1.0, 1.0]), np.array([1.6, 0.8, 2.0])
    c = cfg(lambda_gain=0.0, ip_cost=False, lambda_rank=lambda_rank)
    path, reached, _ = informative_astar(vol, p_s, p_g, lambda p: np.zeros(len(p)), c, LO, HI)
    assert reached
    L = np.sum(np.linalg.norm(np.diff(path[:-1], axis=0), axis=1))  # lattice part
    assert L == pytest.approx(lattice_shortest(p_g - p_s, 0.2), abs=1e-9)


def _wall_with_door(p):
    wall = np.abs(p[:, 1]) < 0.1
    door = (np.abs(p[:, 0]) < 0.5) & (p[:, 2] < 2.2)
    return wall & ~door


def test_astar_goes_through_the_doorway_never_the_wall():
    vol = hand_map(_wall_with_door)
    p_s, p_g = np.array([-2.0, -2.0, 1.0]), np.array([-2.0, 2.0, 1.0])
    path, reached, _ = informative_astar(vol, p_s, p_g, lambda p: np.zeros(len(p)),
                                         cfg(lambda_gain=0.0), LO, HI)
    assert reached
    assert vol.segments_free(path[:-1], path[1:], 0.2).all()
    crossing = path[np.argmin(np.abs(path[:, 1]))]
    assert abs(crossing[0]) < 0.5 and crossing[2] < 2.2
    # A wall without a door blocks it: the plan goes to the nearest reachable node.
    closed = hand_map(lambda p: np.abs(p[:, 1]) < 0.1)
    path, reached, _ = informative_astar(closed, p_s, p_g, lambda p: np.zeros(len(p)),
                                         cfg(lambda_gain=0.0, max_expansions=4000), LO, HI)
    assert not reached and path[-1][1] < 0


def test_gain_bends_the_path_through_a_high_gain_region():
    vol = hand_map()
    p_s, p_g = np.array([-2.0, 0.0, 1.5]), np.array([2.0, 0.0, 1.5])
    # A high-gain corridor beside the straight line (y in (0.15, 1.5)).
    gain = lambda p: ((p[:, 1] > 0.15) & (p[:, 1] < 1.5)).astype(float)  # noqa: E731
    flat, _, _ = informative_astar(vol, p_s, p_g, gain, cfg(lambda_gain=0.0), LO, HI)
    bent, reached, _ = informative_astar(vol, p_s, p_g, gain, cfg(lambda_gain=0.5), LO, HI)
    assert reached
    assert np.max(np.abs(flat[:, 1])) < 1e-9, "straight, ignoring the corridor, without gain"
    inner = bent[1:-1]
    assert gain(inner).mean() > 0.7, "with the paper's lambda_gain the path runs in the corridor"
    assert gain(flat[1:-1]).mean() == 0.0


def test_rrt_reaches_goal_with_checked_edges():
    vol = hand_map(_wall_with_door)
    rng = np.random.default_rng(0)
    p_s, p_g = np.array([-1.0, -1.5, 1.0]), np.array([-1.0, 1.5, 1.0])
    path, reached, _ = informative_rrt(vol, p_s, p_g, lambda p: np.zeros(len(p)),
                                       cfg(ip_cost=False, rrt_neighbour_radius=0.6), LO, HI, rng)
    assert reached
    assert vol.segments_free(path[:-1], path[1:], 0.2).all()


class _FakeNerf:
    """Uncertainty grows with x: a synthetic NeRF for planner tests."""

    def uncertainty_pixels(self, camera, n):
        rng = np.random.default_rng(0)
        return rng.uniform(0, camera.width, n), rng.uniform(0, camera.height, n)

    def view_uncertainty(self, camera, poses, depth_guesses=None, num_rays=None):
        poses = np.asarray(poses)
        return 4.0 + poses[:, 0, 3] + 0.1 * poses[:, 0, 2]  # grows with x; > 0


def _planner(**kw):
    c = cfg(n_loc=60, l_s=1.5, uncertainty_rays=50, filter_rays=50, mlp_epochs=100, **kw)
    return GainFieldPlanner(c, CameraModel(40, 40, math.radians(60)), LO + 0.3, HI - 0.3,
                            [0.0, 0.0, 1.0], 6.0)


def test_sampled_locations_are_empty_and_within_radius():
    vol = hand_map(lambda p: np.linalg.norm(p - [0.5, 0.0, 1.0], axis=1) < 0.6)
    planner = _planner()
    p_s = np.array([-0.5, 0.0, 1.0])
    locs, radius = planner.sample_locations(vol, p_s)
    assert len(locs) == 60 and radius == 1.5
    assert np.all(np.linalg.norm(locs - p_s, axis=1) <= 1.5 + 1e-9)
    assert vol.free_at(locs, planner.cfg.inflation).all()


def test_all_occupied_map_reports_no_candidate_views():
    """No free voxel anywhere: the sampler widens to the whole volume, then gives up with
    a status (it returns at all: no unbounded retry loop).  Its speed is a benchmark's."""
    vol = hand_map(lambda p: np.ones(len(p), bool))
    planner = _planner()
    result = planner.plan_step(vol, _FakeNerf(), np.array([0.0, 0.0, 1.0]))
    assert result.status == "no candidate views"
    assert result.n_query == 0 and len(result.views) == 0
    assert result.radius_used >= np.linalg.norm(planner.hi - planner.lo) - 1e-6  # widened to all


def test_gain_field_fits_a_smooth_field():
    rng = np.random.default_rng(0)
    pts = rng.uniform(LO, HI, size=(300, 3))
    field = lambda p: 0.5 + 0.4 * np.sin(p[:, 0]) * np.cos(0.8 * p[:, 1]) + 0.05 * p[:, 2]  # noqa: E731
    c = cfg(mlp_epochs=600, holdout_fraction=0.2)
    _, r2 = fit_gain_field(pts, field(pts), LO, HI, c, rng)
    assert r2 > 0.9, r2


def test_depth_weight_decays_outside_the_range():
    w = depth_weight(np.array([3.0, 2.5, 4.5, 1.5, 6.0]), 2.5, 4.5)
    assert w[0] == 1.0 and w[3] < 1.0 and w[4] < w[3] < 1.0
    assert w[1] == pytest.approx(math.exp(-1.0))


def test_full_step_plans_towards_high_gain():
    vol = hand_map()
    planner = _planner()
    r = planner.plan_step(vol, _FakeNerf(), np.array([0.0, 0.0, 1.0]))
    assert r.status == "ok" and r.reached_goal
    assert r.goal.position[0] > 0.5, "the fake NeRF is most uncertain at large x"
    assert r.views and np.allclose(r.views[-1].position, r.goal.position)
    assert set(r.timing) == {"T_s", "T_train", "T_query", "T_planner", "T_SP"}
    assert r.timing["T_SP"] == pytest.approx(r.timing["T_train"] + r.timing["T_query"] + r.timing["T_planner"])
    assert r.n_query > 0 and 0 <= r.sample_gains.min() and r.sample_gains.max() == 1.0


def test_each_variant_switch_changes_only_its_field():
    names = {f.name for f in dataclasses.fields(PlannerConfig)}
    switches = {"filter", "gain_field", "ip_cost", "planner"}
    base = PlannerConfig()

    def diff(a, b):
        return {n for n in names if getattr(a, n) != getattr(b, n)}

    v = {k: PlannerConfig.variant(k) for k in VARIANTS}
    assert diff(v["V1"], v["V2"]) == {"ip_cost"}
    assert diff(v["V2"], v["V3"]) == {"planner"}
    assert diff(v["V2"], v["V4"]) == {"gain_field"}
    assert diff(v["V3"], v["V5"]) == {"gain_field"}
    assert diff(v["V5"], v["V6"]) == {"filter"}
    assert all(diff(base, x) <= switches for x in v.values())
    with pytest.raises(ValueError, match="unknown variant 'V7'"):
        PlannerConfig.variant("V7")


def test_switches_change_behaviour():
    vol = hand_map()
    p_s = np.array([0.0, 0.0, 1.0])
    direct = _planner(gain_field=False).plan_step(vol, _FakeNerf(), p_s)
    fitted = _planner(gain_field=True).plan_step(vol, _FakeNerf(), p_s)
    assert np.isnan(direct.fit_r2) and not np.isnan(fitted.fit_r2)
    rrt = _planner(planner="rrt").plan_step(vol, _FakeNerf(), p_s)
    assert rrt.reached_goal and rrt.expansions > 0
    smc = _planner(filter=False).plan_step(vol, _FakeNerf(), p_s)
    assert smc.status == "ok" and len(smc.samples) == 60


def _solid_wall(p):
    return np.abs(p[:, 1]) < 0.1  # a wall across the whole map at y = 0


def test_candidate_locations_lie_in_the_vehicles_own_pocket_of_free_space():
    """A closed wall splits the room: locations on the far side are free but unreachable,
    and a goal there would leave the vehicle planning 'unreachable' in place."""
    vol = hand_map(_solid_wall)
    planner = GainFieldPlanner(cfg(n_loc=60, l_s=2.5), CameraModel(20, 20), LO, HI, np.zeros(3), 6.0)
    p_s = np.array([0.0, -1.0, 1.0])
    free = planner.free_locations(vol, p_s, 2.5)
    assert len(free) > 100 and np.all(free[:, 1] < 0), "only the vehicle's side of the wall"
    reach = planner.reachable_mask(vol, p_s)
    far = vol.index_of(np.array([[0.0, 1.0, 1.0]]))[0][0]
    assert not reach[tuple(far)]
    # with a door the far side joins the pocket
    door = hand_map(_wall_with_door)
    assert np.any(planner.free_locations(door, p_s, 2.5)[:, 1] > 0)


def test_astar_leaves_inflated_space_around_the_start():
    """The map grew around the vehicle: its start lies within the inflation radius of a
    wall.  A* leaves along edges that gain clearance, then plans as usual (before, it could
    not expand the start at all)."""
    vol = hand_map(_solid_wall)
    c = cfg(lambda_gain=0.0, ip_cost=False, inflation=0.4)
    p_s = np.array([0.0, -0.3, 1.0])        # 0.2 m from the wall's face: inside the 0.4 m ball
    assert not vol.free_at(p_s[None], 0.4)[0]
    p_g = np.array([1.5, -1.5, 1.2])
    path, reached, _ = informative_astar(vol, p_s, p_g, lambda p: np.zeros(len(p)), c, LO, HI)
    assert reached and np.linalg.norm(path[-1] - p_g) < 1e-9
    assert np.all(np.abs(path[:, 1]) > 0.1), "never into the wall"
    # an unreachable goal behind the wall is still reported as such
    path, reached, _ = informative_astar(vol, p_s, np.array([0.0, 1.5, 1.0]),
                                         lambda p: np.zeros(len(p)), c, LO, HI)
    assert not reached


def test_planner_system_stops_a_mission_that_cannot_move_instead_of_spending_its_budget():
    """The planner system alone (FixValue in, Eval out): a core that reaches no goal and
    plans a path of zero length ends the plan with 'done: stuck' after three such steps;
    a step that moves resets the count."""
    from pydrake.common.value import AbstractValue

    from gainfield.plan import Handle
    from gainfield.planner import StepResult, View
    from gainfield.systems.gain_field_planner import GainFieldPlannerSystem

    class StuckCore:
        cfg = cfg()
        lo, hi, center = LO, HI, np.zeros(3)

        def __init__(self):
            self.moves = []

        def plan_step(self, vol, nerf, p_s):
            move = self.moves.pop(0) if self.moves else 0.0
            path = np.array([p_s, p_s + [move, 0.0, 0.0]])
            return StepResult("goal unreachable: planned to the nearest reachable node", path,
                              [View(path[-1], 0.0, 0.0, 1.0)], reached_goal=False)

    class Model:
        keyframes = [object()]

    core = StuckCore()
    core.moves = [0.0, 0.0, 1.0]  # the third step moves 1 m: the count starts again
    system = GainFieldPlannerSystem(core, view_budget=20, start_position=[0.0, -1.0, 1.0],
                                    seed_count=1)
    ctx = system.CreateDefaultContext()
    system.state_input.FixValue(ctx, np.r_[0.0, -1.0, 1.0, np.zeros(9)])
    system.map_input.FixValue(ctx, AbstractValue.Make(Handle(hand_map(), 1)))
    system.nerf_input.FixValue(ctx, AbstractValue.Make(Handle(Model(), 1)))
    statuses = []
    for _ in range(8):
        plan = system.GetOutputPort("plan").Eval(ctx)
        system.progress_input.FixValue(ctx, [float(plan.plan_id), 0.0, 1.0])  # previous plan flown
        system.Replan(ctx, ctx.get_mutable_state())
        statuses.append(system.GetOutputPort("plan").Eval(ctx).status)
        if statuses[-1].startswith("done"):
            break
    assert statuses[0] == "seed views"
    assert statuses[-1].startswith("done: stuck"), statuses
    assert len(system.results) == 6  # 2 stuck, 1 move, then 3 stuck in a row
