"""Gain-field planner on hand-built maps: A*, RRT, sampling, g_phi, variants."""

import dataclasses
import math

import numpy as np
import pytest

from gainfield.camera import CameraModel, view_pose
from gainfield.planner import (VARIANTS, GainFieldPlanner, PlannerConfig, depth_weight,
                               edges_free, fit_gain_field, informative_astar, informative_rrt, r_squared, spearman)
from gainfield.tsdf import TsdfVolume
from gainfield.planning import View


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


def test_smc_candidates_stay_inside_the_flight_volume():
    """NeurAR's SMC moves samples by Gaussian steps: they must stay in the flight volume
    (a sample that drifted below its floor once led a V5 mission into the ground)."""
    vol = hand_map()
    planner = GainFieldPlanner(cfg(n_loc=60, l_s=1.5, uncertainty_rays=20, filter=False),
                               CameraModel(20, 20, math.radians(60)), [-2.0, -2.0, 0.8],
                               [2.0, 2.0, 2.5], [0.0, 0.0, 1.0], 6.0)
    for p_s in ([0.0, 0.0, 0.85], [1.9, -1.9, 2.45]):   # at the floor, in a top corner
        locs, views, _ = planner.smc_locations(vol, _FakeNerf(), np.array(p_s))
        assert len(locs) == 60
        assert np.all(locs >= planner.lo - 1e-9) and np.all(locs <= planner.hi + 1e-9), locs.min(axis=0)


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
    c = cfg(mlp_epochs=600)
    model = fit_gain_field(pts[:240], field(pts[:240]), LO, HI, c)
    held = pts[240:]
    assert r_squared(model.predict(held), field(held)) > 0.9
    assert spearman(model.predict(held), field(held)) > 0.9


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
    assert set(r.timing) == {"T_s", "T_train", "T_query", "T_planner", "T_SP", "T_views", "T_diagnostics"}
    assert r.n_query > 0 and 0 <= r.sample_gains.min() and r.sample_gains.max() == 1.0


# Table I of the paper: Filter, g_phi, IP, planner.
TABLE_I = {"V1": (False, False, False, "rrt"), "V2": (False, False, True, "rrt"),
           "V3": (False, False, True, "astar"), "V4": (False, True, True, "rrt"),
           "V5": (False, True, True, "astar"), "V6": (True, True, True, "astar")}


def test_each_variant_has_table_one_switches_and_nothing_else_changed():
    names = {f.name for f in dataclasses.fields(PlannerConfig)}
    switches = ("filter", "gain_field", "ip_cost", "planner")
    base = PlannerConfig()
    assert set(VARIANTS) == set(TABLE_I)
    for name, row in TABLE_I.items():
        c = PlannerConfig.variant(name)
        assert tuple(getattr(c, k) for k in switches) == row, name
        neurar = ("candidates", "depth_weight", "path_cost")
        assert all(getattr(c, n) == getattr(base, n) for n in names - set(switches) - set(neurar)), name
        # V1 is NeurAR: its candidates, Eq. 1's gain and its tree; V2..V6 the paper's pipeline
        expected = ("smc", False, "neurar") if name == "V1" else ("uniform", True, "ip")
        assert tuple(getattr(c, n) for n in neurar) == expected, name
    with pytest.raises(ValueError, match="unknown variant 'V7'"):
        PlannerConfig.variant("V7")


class _RecordingNerf(_FakeNerf):
    """The fake field, recording every pose it scores and sleeping ``per_pose`` s for each."""

    def __init__(self, per_pose=0.0):
        self.per_pose = per_pose
        self.poses = []
        self.batches = []

    def view_uncertainty(self, camera, poses, depth_guesses=None, num_rays=None):
        import time

        self.poses.extend(np.asarray(poses))
        self.batches.append(len(poses))
        time.sleep(self.per_pose * len(poses))
        return super().view_uncertainty(camera, poses, depth_guesses, num_rays)


def dirs_at(planner, p):
    return planner.directions(p)


def _on_lattice(path, origin, step):
    k = (np.asarray(path) - origin) / step
    return np.allclose(k, np.rint(k), atol=1e-9)


def test_switches_change_behaviour():
    """Each switch changes what the step does, not only a field: A* paths lie on the
    l_step lattice from the start and RRT's do not; the filter scores exactly top_k TSDF-
    best directions per location with the NeRF (off: one look-at view per SMC sample, over
    smc_rounds + 1 rounds); g_phi answers the search's queries (direct: every query is
    a NeRF view); without the IP cost the gain does not bend the path."""
    vol = hand_map()
    p_s = np.array([0.0, 0.0, 1.0])
    astar = _planner().plan_step(vol, _FakeNerf(), p_s)
    rrt = _planner(planner="rrt").plan_step(vol, _FakeNerf(), p_s)
    assert astar.reached_goal and rrt.reached_goal and rrt.expansions > 0
    assert _on_lattice(astar.path[:-1], p_s, 0.2)
    assert not _on_lattice(rrt.path[:-1], p_s, 0.2)

    # filter on: the NeRF scores n_loc x top_k views at sampling, the top 3 by TSDF cost
    nerf = _RecordingNerf()
    planner = _planner()
    p = planner.sample_locations(vol, p_s)[0][:4]
    planner.best_directions(vol, nerf, p)
    assert len(nerf.poses) == 4 * planner.cfg.top_k
    dirs = planner.directions(p[0])
    costs = [vol.view_cost(view_pose(p[0], y, pt), planner.filter_rays, planner.cfg.view_cost)[0]
             for y, pt in dirs]
    top = sorted(np.argsort(costs)[::-1][:planner.cfg.top_k])
    expected = [view_pose(p[0], *dirs[k]) for k in top]
    assert np.allclose(np.array(nerf.poses[:planner.cfg.top_k]), np.array(expected))
    unfiltered = _RecordingNerf()
    _planner(filter=False).best_directions(vol, unfiltered, p)
    assert len(unfiltered.poses) == 4 * len(dirs)  # every direction goes to the NeRF
    # the filter changes the filter only: V5 and V6 (same seed) sample the same locations
    # and directions; V5 scores all of them with the NeRF, V6 the top_k of each
    v5_nerf, v6_nerf = _RecordingNerf(), _RecordingNerf()
    v5 = _planner(filter=False, gain_field=True).plan_step(vol, v5_nerf, p_s)
    v6 = _planner(filter=True, gain_field=True).plan_step(vol, v6_nerf, p_s)
    assert np.array_equal(v5.samples, v6.samples) and len(v5.samples) == 60
    assert v5_nerf.batches[0] == 60 * len(dirs) and v6_nerf.batches[0] == 60 * planner.cfg.top_k
    for a, b in zip(v5.sample_views[:10], v6.sample_views[:10]):
        assert (a.yaw, a.pitch) in dirs_at(planner, a.position) and (b.yaw, b.pitch) in dirs_at(planner, b.position)
    # NeurAR's candidates (V1): look-at +-10 degrees, n_loc per SMC round
    nerf = _RecordingNerf()
    smc = _planner(filter=False, gain_field=True, candidates="smc")
    r = smc.plan_step(vol, nerf, p_s)
    assert r.status == "ok" and len(r.samples) == 60
    assert nerf.batches[:smc.cfg.smc_rounds + 1] == [60 * 3] * (smc.cfg.smc_rounds + 1)

    # g_phi: the search's queries never reach the NeRF; direct: each one is a NeRF view
    fitted_nerf, direct_nerf = _RecordingNerf(), _RecordingNerf()
    fitted = _planner(gain_field=True, gain_check_samples=0).plan_step(vol, fitted_nerf, p_s)
    direct = _planner(gain_field=False).plan_step(vol, direct_nerf, p_s)
    assert "gphi_spearman_heldout" not in fitted.extra and "gphi_spearman_fit" in fitted.extra
    assert fitted.n_query > 0 and direct.n_query > 0
    sampled = 60 * 3  # n_loc x top_k scored at sampling
    assert len(fitted_nerf.poses) <= sampled + 3 * len(fitted.views)
    assert len(direct_nerf.poses) >= sampled + direct.n_query

    # gain_fit_fraction < 1 (an ablation): g_phi sees a subset, the mission's samples do not change
    part = _planner(gain_field=True, gain_check_samples=0, gain_fit_fraction=0.5).plan_step(
        vol, _RecordingNerf(), p_s)
    assert np.array_equal(part.samples, fitted.samples)
    assert part.extra["gphi_spearman_fit"] != fitted.extra["gphi_spearman_fit"]

    # IP cost off: the gain corridor that bends an informative path is ignored
    p0, p1 = np.array([-2.0, 0.0, 1.5]), np.array([2.0, 0.0, 1.5])
    gain = lambda q: ((q[:, 1] > 0.15) & (q[:, 1] < 1.5)).astype(float)  # noqa: E731
    plain, _, _ = informative_astar(vol, p0, p1, gain, cfg(lambda_gain=0.5, ip_cost=False), LO, HI)
    assert np.max(np.abs(plain[:, 1])) < 1e-9


def test_step_timing_attributes_the_work_it_measured():
    """A field that sleeps 0.2 ms a view: the NeRF views scored while sampling are in T_s,
    every query of the direct search (one NeRF view each) is in T_query, and T_SP (the
    paper's planning time: g_phi's training, its queries and the search) holds them;
    with g_phi the search's queries cost MLP time only."""
    import time

    vol = hand_map()
    p_s = np.array([0.0, 0.0, 1.0])
    per_pose = 2e-4
    t = time.perf_counter()
    direct = _planner(gain_field=False).plan_step(vol, _RecordingNerf(per_pose), p_s)
    wall = time.perf_counter() - t
    T = direct.timing
    assert T["T_s"] >= per_pose * 60 * 3
    assert T["T_query"] >= per_pose * direct.n_query
    assert T["T_train"] < 0.05 and T["T_SP"] >= T["T_query"] + T["T_planner"]
    assert T["T_s"] + T["T_SP"] <= wall
    fitted = _planner(gain_field=True).plan_step(vol, _RecordingNerf(per_pose), p_s)
    assert fitted.timing["T_query"] < per_pose * fitted.n_query
    assert fitted.timing["T_train"] > 0 and fitted.timing["T_SP"] >= fitted.timing["T_train"]


def _dijkstra(vol, p_s, p_g, c, lo, hi):
    """Shortest path length over A*'s lattice and edge checks, by Dijkstra: the yardstick."""
    import heapq

    step = c.l_step
    goal = tuple(int(a) for a in np.rint((p_g - p_s) / step))
    dist, heap, done = {(0, 0, 0): 0.0}, [(0.0, (0, 0, 0))], set()
    offsets = [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)]
    while heap:
        d, key = heapq.heappop(heap)
        if key in done:
            continue
        if key == goal:
            return d
        done.add(key)
        p = p_s + step * np.array(key, float)
        nbrs = [tuple(a + b for a, b in zip(key, o)) for o in offsets]
        pts = p_s + step * np.array(nbrs, float)
        ok = np.all((pts >= lo - 1e-9) & (pts <= hi + 1e-9), axis=1)
        ok[ok] = vol.segments_free(np.repeat(p[None], ok.sum(), 0), pts[ok], c.inflation)
        for n, q, f in zip(nbrs, pts, ok):
            if f and n not in done:
                nd = d + float(np.linalg.norm(q - p))
                if nd < dist.get(n, math.inf):
                    dist[n] = nd
                    heapq.heappush(heap, (nd, n))
    return math.inf


# Six boxes (centre, half extents) where A* discovers some nodes first through a worse
# parent (found by searching seeded random clutter): without re-parenting the path is
# 0.166 m longer than Dijkstra's.
CLUTTER = [([2.04, -2.46, 0.8], [0.34, 0.64, 0.65]), ([0.07, -2.39, 0.92], [0.74, 0.48, 0.66]),
           ([2.03, -0.53, 1.86], [0.56, 0.47, 0.47]), ([-0.88, -1.11, 1.32], [0.36, 0.24, 0.78]),
           ([0.36, -0.82, 1.47], [0.7, 0.3, 0.29]), ([-1.32, 1.8, 1.16], [0.76, 0.72, 0.43])]


def _clutter(p):
    return np.any([np.all(np.abs(p - np.array(c)) < h, axis=1) for c, h in CLUTTER], axis=0)


@pytest.mark.parametrize("lambda_rank,bound,where", [(1.0, 1.0, "door"), (1.5, 1.5, "door"),
                                                     (1.0, 1.0, "clutter")])
def test_astar_against_dijkstra(lambda_rank, bound, where):
    """A wall with a door (or a cluttered room), the goal on the lattice behind it: with
    lambda_rank = 1 and no IP cost A* (admissible, consistent heuristic) finds Dijkstra's
    length; with 1.5 (weighted A*) within 1.5 x.  Catches re-parenting and closed-set bugs
    that empty-space tests cannot."""
    if where == "door":
        vol = hand_map(_wall_with_door)
        p_s, p_g = np.array([-2.4, -2.0, 1.0]), np.array([-1.8, 1.6, 1.4])
    else:
        vol = hand_map(_clutter)
        p_s, p_g = np.array([-2.4, -2.4, 1.0]), np.array([2.2, 2.2, 1.4])
    c = cfg(lambda_gain=0.0, ip_cost=False, lambda_rank=lambda_rank, goal_tolerance=0.0)
    path, reached, _ = informative_astar(vol, p_s, p_g, lambda p: np.zeros(len(p)), c, LO, HI)
    assert reached and np.allclose(path[-2], p_g)  # the goal is a lattice node
    L = float(np.sum(np.linalg.norm(np.diff(path[:-1], axis=0), axis=1)))
    best = _dijkstra(vol, p_s, p_g, c, LO, HI)
    straight = lattice_shortest(p_g - p_s, 0.2)
    assert best > straight + 0.1, "obstacles force a detour (the test would be empty otherwise)"
    if bound == 1.0:
        assert L == pytest.approx(best, abs=1e-9)
    else:
        assert best - 1e-9 <= L <= bound * best


def test_gain_is_uncertainty_times_the_depth_weight_of_the_mean_z_depth():
    """A fake field with sigma^2 = 1 that records its depth guesses, a wall at y = 0 (face
    at y = -0.1) and views facing it at known distances: each view's gain is exp(-alpha
    |d_v - d_u|) (alpha = 2 / (d_max - d_min) = 1, d_u = 3.5) with d_v the mean *z-depth*
    within one voxel (the range would read up to 20% more off-axis at 5 m); 1 inside
    (d_min, d_max); a view facing away hits nothing and takes the far fallback d_far = 6;
    the field receives the ray-cast z-depths as its guesses."""
    from gainfield.planner import View

    class UnitField(_FakeNerf):
        def __init__(self):
            self.guesses = None

        def view_uncertainty(self, camera, poses, depth_guesses=None, num_rays=None):
            self.guesses = depth_guesses
            return np.ones(len(poses))

    vol = TsdfVolume((-6, -7, 0), (6, 3, 3), 0.1, truncation=0.3, d_far=8.0)
    vol.count[:] = 1
    idx = np.argwhere(np.ones(tuple(vol.dims), bool))
    occ = (np.abs(vol.centers(idx)[:, 1]) < 0.1).reshape(tuple(vol.dims))
    vol.tsdf[occ], vol.weight[occ] = -1.0, 1.0
    vol.version += 1
    planner = GainFieldPlanner(cfg(d_min=2.5, d_max=4.5, uncertainty_rays=200),
                               CameraModel(40, 40, math.radians(60)), (-6, -7, 0), (6, 3, 3),
                               [0.0, 0.0, 1.5], 6.0)
    field = UnitField()
    distances = [1.03, 3.03, 5.03]   # camera to the face at y = -0.1 (off the voxel faces)
    views = [View(np.array([0.0, -0.1 - d, 1.5]), math.pi / 2, 0.0) for d in distances]
    views.append(View(np.array([0.0, -1.13, 1.5]), -math.pi / 2, 0.0))  # facing away
    gains = planner.view_gains(vol, field, views)
    for g, d in zip(gains[:3], distances):
        inside = 2.5 < d < 4.5
        lo_w, hi_w = (1.0, 1.0) if inside else (math.exp(-abs(d + 0.1 - 3.5)), math.exp(-abs(d - 0.1 - 3.5)))
        assert min(lo_w, hi_w) - 1e-9 <= g <= max(lo_w, hi_w) + 1e-9, (d, g)
    assert gains[3] == pytest.approx(math.exp(-abs(6.0 - 3.5)))
    G = np.asarray(field.guesses)
    assert G.shape == (4, 200)
    for row, d in zip(G[:3], distances):
        hits = np.isfinite(row)
        assert hits.mean() > 0.4 and np.all(np.abs(row[hits] - d) <= 0.1 + 1e-9)  # (the wall is 3 m tall)
    assert not np.isfinite(G[3]).any()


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


def test_goals_and_paths_keep_clear_of_unobserved_space_and_a_start_in_its_margin_leaves_it():
    """Childroom seed 2 collided descending to a goal one voxel above unobserved space
    (the bed's top, unseen, lay in it).  With ``unobserved_inflation`` the planner's free
    space keeps that far from unobserved voxels: no candidate location inside the margin,
    and A* from a start inside it climbs out along edges that never lose clearance."""
    vol = hand_map()
    unseen = vol.centers(np.argwhere(np.ones(tuple(vol.dims), bool)))[:, 2] < 0.5
    vol.count[unseen.reshape(tuple(vol.dims))] = 0     # below z = 0.5: never observed
    vol.unobserved_inflation = 0.2
    vol.version += 1
    planner = GainFieldPlanner(cfg(n_loc=60, l_s=2.5, inflation=0.4), CameraModel(20, 20), LO, HI,
                               np.zeros(3), 6.0)
    p_s = np.array([0.0, 0.0, 0.55])          # one voxel above the highest unobserved centre
    assert not vol.free_at(p_s[None], 0.4)[0]
    free = planner.free_locations(vol, p_s, 2.5)
    assert len(free) > 100 and free[:, 2].min() > 0.45 + 0.2, "0.2 m above z = 0.45"
    c = cfg(lambda_gain=0.0, ip_cost=False, inflation=0.4)
    p_g = np.array([1.0, 1.0, 1.5])
    path, reached, _ = informative_astar(vol, p_s, p_g, lambda p: np.zeros(len(p)), c, LO, HI)
    assert reached and np.linalg.norm(path[-1] - p_g) < 1e-9
    z = path[:, 2]
    inside = np.flatnonzero(~vol.free_at(path, 0.4))
    assert np.array_equal(inside, np.arange(len(inside))), "the margin only at the start"
    assert np.all(np.diff(z[:len(inside) + 1]) > 0), "out of the margin, never deeper in"
    # A goal inside the margin is not free: the planner cannot pick it.
    assert not vol.free_at(np.array([[1.0, 1.0, 0.6]]), 0.4)[0]


def test_an_escape_from_the_unobserved_margin_never_enters_the_occupied_inflation():
    """A start blocked only by unobserved space (below it) but outside a wall's inflation
    may not leave towards the wall: an escape goes no deeper into either margin and enters
    neither (the combined margin alone let cabin flights pass 0.53 m from the cabin inside
    the 0.6 m inflation)."""
    vol = hand_map(_solid_wall)
    unseen = vol.centers(np.argwhere(np.ones(tuple(vol.dims), bool)))[:, 2] < 0.5
    vol.count[unseen.reshape(tuple(vol.dims))] = 0
    vol.unobserved_inflation = 0.2
    vol.version += 1
    a = np.array([[0.05, -0.65, 0.55]])     # wall centres at y = -0.05: 0.6 m, outside 0.4
    assert not vol.free_at(a, 0.4)[0]       # ... but 0.1 m above unobserved space (z 0.45)
    up, towards_wall, along = a + [0, 0, 0.2], a + [0, 0.3, 0], a + [0.3, 0, 0]
    free = edges_free(vol, np.repeat(a, 3, 0), np.vstack([up, towards_wall, along]), 0.4,
                      np.ones(3, bool))
    assert free.tolist() == [True, False, True]
    # Towards the wall the margins' minimum stays -0.1 (0.3 - 0.4 = 0.1 - 0.2): the combined
    # margin allowed it.  Down from 0.2 m above unobserved space: deeper into its margin.
    a2 = a + [0, 0, 0.1]
    down = a                                # an EMPTY voxel
    assert vol.state_at(down)[0] == 1 and not edges_free(vol, a2, down, 0.4, np.ones(1, bool))[0]


def _wall_with_slit(p):
    """A wall at y = 0 whose opening x in (-0.3, 0.2) leaves, at a 0.2 m inflation, one
    column of free voxel centres (x = -0.05) through it."""
    return (np.abs(p[:, 1]) < 0.1) & ~((p[:, 0] > -0.3) & (p[:, 0] < 0.2))


class _FakeNerfY(_FakeNerf):
    def view_uncertainty(self, camera, poses, depth_guesses=None, num_rays=None):
        return 4.0 + np.asarray(poses)[:, 1, 3]      # grows with y: across the wall


def test_a_goal_behind_a_one_voxel_passage_is_reached_through_the_free_voxel_chain():
    """Childroom seed 0 spent 4 steps in a row 'unreachable': the candidate filter joins
    free voxels, A* walks a 0.2 m lattice anchored at the vehicle, and a passage one voxel
    wide joins the first but admits no lattice edge.  The planner then flies the pocket's
    chain of free voxels, every edge of it free."""
    lo, hi = np.array([-1.5, -1.5, 0.0]), np.array([1.5, 1.5, 1.5])
    vol = hand_map(_wall_with_slit, lo=lo, hi=hi)
    c = cfg(n_loc=60, l_s=2.5, uncertainty_rays=50, filter_rays=50, mlp_epochs=100)
    planner = GainFieldPlanner(c, CameraModel(40, 40, math.radians(60)), lo, hi, [0.0, 0.0, 0.7], 6.0)
    p_s, p_g = np.array([0.05, -1.05, 0.75]), np.array([0.05, 1.05, 0.75])
    slit = np.array([[x, 0.05, 0.75] for x in (-0.15, -0.05, 0.05)])
    assert vol.free_at(slit, 0.2).tolist() == [False, True, False]
    assert planner.reachable_mask(vol, p_s)[tuple(vol.index_of(p_g[None])[0][0])]
    path, reached, _ = informative_astar(vol, p_s, p_g, lambda p: np.zeros(len(p)), c, lo, hi)
    assert not reached, "no lattice edge through the slit"
    chain = planner.pocket_path(vol, p_s, p_g)
    assert np.allclose(chain[0], p_s) and np.allclose(chain[-1], p_g)
    assert vol.segments_free(chain[:-1], chain[1:], 0.2).all()
    crossing = chain[np.argmin(np.abs(chain[:, 1]))]
    assert abs(crossing[0] + 0.05) < 0.05 + 1e-9, "through the slit"
    L = np.sum(np.linalg.norm(np.diff(chain, axis=0), axis=1))
    assert L < 1.3 * np.linalg.norm(p_g - p_s), "shortened, not a staircase of voxels"
    # Behind a closed wall there is no chain: the goal is not in the pocket.
    closed = hand_map(_solid_wall, lo=lo, hi=hi)
    assert planner.pocket_path(closed, p_s, p_g) is None
    # A whole step: the best view lies across the wall; the search misses it, the chain not.
    r = planner.plan_step(vol, _FakeNerfY(), p_s)
    assert r.reached_goal and r.goal.position[1] > 0.1, r.status
    assert "free-voxel chain" in r.status and np.allclose(r.path[-1], r.goal.position)
    assert vol.segments_free(r.path[:-1], r.path[1:], 0.2).all()


def test_a_chain_from_a_start_in_blocked_space_escapes_first_then_keeps_clear():
    """From a start inside the inflation (the map grew around the vehicle), the chain's
    first edge is an escape to the nearest free voxel of the pocket (no deeper into either
    margin); every later edge is free at the full inflation."""
    vol = hand_map(_solid_wall)
    planner = GainFieldPlanner(cfg(n_loc=60, l_s=2.5), CameraModel(20, 20), LO, HI, np.zeros(3), 6.0)
    p_s = np.array([0.02, -0.22, 1.03])      # 0.17 m from the wall's voxels: blocked at 0.2
    assert not vol.free_at(p_s[None], 0.2)[0]
    p_g = np.array([-1.45, -1.55, 0.55])
    chain = planner.pocket_path(vol, p_s, p_g)
    assert np.allclose(chain[0], p_s) and np.allclose(chain[-1], p_g)
    assert edges_free(vol, chain[:1], chain[1:2], 0.2, np.ones(1, bool))[0]
    assert vol.free_at(chain[1:], 0.2).all()
    assert vol.segments_free(chain[1:-1], chain[2:], 0.2).all()


def test_planner_system_stops_a_mission_that_cannot_move_instead_of_spending_its_budget():
    """The planner system alone (FixValue in, Eval out): a core that reaches no goal and
    plans a path of zero length ends the plan with 'done: stuck' after three such steps;
    a step that moves resets the count."""
    from pydrake.common.value import AbstractValue

    from gainfield.camera import CameraModel
    from gainfield.plan import Handle
    from gainfield.planning import PlannerSetup, StepResult, View, ViewPathPlanner
    from gainfield.systems.view_path_planner import ViewPathPlannerSystem

    class StuckCore(ViewPathPlanner):
        def __init__(self):
            super().__init__(PlannerSetup(CameraModel(), LO, HI, np.zeros(3), cfg(), 6.0, False))
            self.moves = []

        def plan(self, request):
            p_s = request.position
            move = self.moves.pop(0) if self.moves else 0.0
            path = np.array([p_s, p_s + [move, 0.0, 0.0]])
            return StepResult("goal unreachable: planned to the nearest reachable node", path,
                              [View(path[-1], 0.0, 0.0, 1.0)], reached_goal=False)

    class Model:
        keyframes = [object()]

    core = StuckCore()
    core.moves = [0.0, 0.0, 1.0]  # the third step moves 1 m: the count starts again
    system = ViewPathPlannerSystem(core, view_budget=20, start_position=[0.0, -1.0, 1.0],
                                    seed_count=1)
    ctx = system.CreateDefaultContext()
    system.state_input.FixValue(ctx, np.r_[0.0, -1.0, 1.0, np.zeros(9)])
    the_map = hand_map()
    system.map_input.FixValue(ctx, AbstractValue.Make(Handle(the_map, the_map.version)))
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


def test_views_along_the_path_every_l_view_goal_last_and_flown_as_planned():
    """A 7 m path (A*-like, on a lattice): views at 2 m and 4 m of path (none within
    l_view / 2 of the goal), the goal view last; the plan the tracker flies stops at each
    view (capture waypoints, in order) and keeps the path's corners, merging only its
    collinear lattice points, so the flown path is the planned one."""
    from gainfield.planner import drop_collinear, plan_from
    from gainfield.planning import StepResult, View

    vol = hand_map()
    planner = _planner(l_view=2.0)
    corner = np.array([[-2.0 + 0.2 * k, -1.0, 1.0] for k in range(21)])        # 4 m along x
    up = np.array([[2.0, -1.0 + 0.2 * k, 1.0] for k in range(1, 16)])        # 3 m along y
    path = np.vstack([corner, up])
    goal = View(path[-1], 0.0, 0.0, 1.0)
    views = planner.views_on_path(vol, _FakeNerf(), path, goal, reached=True)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    at = [float(s[np.argmin(np.linalg.norm(path - v.position, axis=1))]) for v in views]
    assert at == pytest.approx([2.0, 4.0, 7.0])
    assert views[-1] is goal
    for v in views[:-1]:   # each its best direction by the gain pipeline
        assert (v.yaw, v.pitch) in planner.directions(v.position)
    plan = plan_from(StepResult("ok", path, views, goal=goal, reached_goal=True), 1, 10)
    pts = np.array([w.position for w in plan.waypoints])
    assert [w.view for w in plan.waypoints] == [True, True, True]   # the 4 m view is the corner
    assert np.allclose(pts[0], [0.0, -1.0, 1.0]) and np.allclose(pts[1], [2.0, -1.0, 1.0])
    assert np.allclose(pts[-1], path[-1])
    # the polyline through the waypoints is the planned path (same length, same corner)
    flown = np.vstack([path[0], pts])
    assert np.sum(np.linalg.norm(np.diff(flown, axis=0), axis=1)) == pytest.approx(7.0)
    assert len(drop_collinear(path)) == 3   # start, the corner, the end
    assert plan_from(StepResult("ok", path, views, goal=goal), 1, 2).num_views == 2   # budget cut


def test_neurar_gain_is_eq1_and_its_tree_grows_towards_high_gain_samples():
    """V1's gain is the neural uncertainty alone (Eq. 1); V2's is weighted by the view
    depth (Eq. 4), which for a view of nothing (d_v = d_far, outside [d_min, d_max]) is
    below 1.  NeurAR's RRT draws 80% of its samples from the high-gain sample space, so its
    paths bend through it: with the space off to +y, the path to a goal on the x axis
    leaves the axis far more than with the space on the axis."""
    from gainfield.planner import neurar_rrt

    vol = hand_map()
    v1, v2 = _planner(**VARIANTS["V1"]), _planner(**VARIANTS["V2"])
    views = [View(np.array([0.0, 0.0, 1.0]), 0.0, 0.0)]
    sigma2 = _FakeNerf().view_uncertainty(None, [view_pose(views[0].position, 0.0, 0.0)])
    assert v1.view_gains(vol, _FakeNerf(), views) == pytest.approx(sigma2)
    assert v2.view_gains(vol, _FakeNerf(), views) < 0.5 * sigma2
    c = cfg(l_s=2.0, goal_tolerance=0.3, rrt_neighbour_radius=0.6)
    p0, p1 = np.array([-2.0, 0.0, 1.5]), np.array([2.0, 0.0, 1.5])
    side = np.array([[0.0, 2.0, 1.5]]) + np.random.default_rng(0).normal(0, 0.2, (20, 3))
    on_axis = np.array([[x, 0.0, 1.5] for x in np.linspace(-2, 2, 20)])
    dev_side, dev_axis = [], []
    for seed in range(4):
        path, reached, _ = neurar_rrt(vol, p0, p1, side, c, LO, HI, np.random.default_rng(seed))
        assert reached and vol.segments_free(path[:-1], path[1:], c.inflation).all()
        dev_side.append(np.max(path[:, 1]))
        path, reached, _ = neurar_rrt(vol, p0, p1, on_axis, c, LO, HI, np.random.default_rng(seed))
        dev_axis.append(np.max(np.abs(path[:, 1])))
    assert np.mean(dev_side) > 1.0 and np.mean(dev_side) > 3 * np.mean(dev_axis)


@pytest.mark.parametrize("tree", ["rrt", "neurar"])
def test_an_rrt_leaves_a_start_inside_inflated_space(tree):
    """The map can grow around the vehicle (a surface seen close by): a start within the
    inflation radius of an obstacle.  A* leaves along empty voxels towards more clearance;
    both RRTs (V2/V4's and NeurAR's) must too, or every goal is unreachable and the
    mission stalls in place (V1 did, at full size, after 9 steps)."""
    from gainfield.planner import neurar_rrt

    vol = hand_map(lambda p: (p[:, 0] > 0.0) & (p[:, 0] < 0.4))      # a wall at x in (0, 0.4)
    c = cfg(inflation=0.6, goal_tolerance=0.3, l_s=2.0, rrt_neighbour_radius=0.6, planner="rrt")
    p0, goal = np.array([-0.25, 0.0, 1.5]), np.array([-2.5, 0.0, 1.5])
    assert not vol.free_at(p0[None], c.inflation)[0]
    rng = np.random.default_rng(0)
    if tree == "rrt":
        path, reached, _ = informative_rrt(vol, p0, goal, lambda q: np.zeros(len(q)), c, LO, HI, rng)
    else:
        path, reached, _ = neurar_rrt(vol, p0, goal, np.array([[-2.0, 0.0, 1.5]]), c, LO, HI, rng)
    assert reached and np.linalg.norm(path[-1] - goal) < 1e-9
    assert vol.segments_free(path[:-1], path[1:], 0.0).all()     # through empty voxels only
    out = vol.free_at(path[:-1], c.inflation)                    # once clear, it stays clear
    assert out.any() and vol.segments_free(path[:-1][out], path[1:][out], c.inflation).all()
