"""The volumetric baselines (gainfield.volumetric): each gain on hand-made voxel maps with
known answers, and each planner's step through the planner interface."""

import math
import types

import numpy as np
import pytest

from gainfield.camera import CameraModel
from gainfield.planning import PlannerSetup, PlanRequest
from gainfield.tsdf import TsdfVolume
from gainfield.volumetric import AepPlanner, IppPlanner, best_window

LO, HI = np.array([-5.0, -5.0, -5.0]), np.array([5.0, 5.0, 5.0])
P = np.array([0.0, 0.0, 0.0])


def _map(observed=None, occupied=None, weight=1.0, voxel=0.1):
    """Unobserved everywhere, except where ``observed(points)`` (EMPTY) and ``occupied``
    (OCCUPIED, with surface weight ``weight``)."""
    vol = TsdfVolume(LO, HI, voxel, truncation=0.3)
    pts = vol.centers(np.argwhere(np.ones(tuple(vol.dims), bool))).reshape(*vol.dims, 3)
    if observed is not None:
        vol.count[observed(pts)] = 1
    if occupied is not None:
        occ = occupied(pts)
        vol.count[occ] = 1
        vol.tsdf[occ] = -1.0
        vol.weight[occ] = weight
    vol.version += 1
    return vol


def _setup(d_f=2.0, indoor=True):
    planning = types.SimpleNamespace(l_s=3.0, d_f=d_f, inflation=0.3, l_step=0.2, goal_tolerance=0.3,
                                     d_min=1.0, d_max=3.0)
    return PlannerSetup(CameraModel(40, 40, math.radians(60)), LO, HI, np.zeros(3), planning, d_f,
                        indoor=indoor, seed=0)


def test_best_window_is_the_best_circular_run_of_columns():
    cols = np.zeros(36)
    cols[[35, 0, 1]] = 1.0           # wraps around -pi / +pi
    az = -math.pi + (np.arange(36) + 0.5) * math.radians(10)
    total, yaw = best_window(cols, az, math.radians(30))
    assert total == 3.0 and abs(abs(yaw) - math.pi) < math.radians(5.01)


def test_aep_gain_is_the_unknown_volume_of_the_view_sector():
    """All unknown: the gain is the sector's volume r^3 / 3 x window x (cos phi1 - cos phi2)
    (AEP's cubature converges to it); known empty space adds nothing (the best yaw turns to
    the unknown), and an occupied shell at 1 m cuts every ray there."""
    aep = AepPlanner(_setup(d_f=2.0))
    g, _ = aep.gain(_map(), P)
    k = round(aep.hfov / math.radians(10))
    n_pol = round(aep.vfov / math.radians(10))
    window, band = k * math.radians(10), n_pol * math.radians(10)
    exact = 2.0 ** 3 / 3.0 * window * 2.0 * math.sin(0.5 * band)
    assert g == pytest.approx(exact, rel=0.08)
    # x > 0 observed (empty): the best window lies in the unknown half and holds as much
    g_half, yaw = aep.gain(_map(observed=lambda p: p[..., 0] > 0), P)
    assert g_half == pytest.approx(g, rel=0.02)
    assert math.cos(yaw) < -math.sin(0.5 * aep.hfov) + 1e-6, yaw   # the whole window in x < 0
    # an occupied shell at 1 m around the view: rays stop there, (1 m / 2 m)^3 of the volume
    shell = _map(occupied=lambda p: np.abs(np.linalg.norm(p, axis=-1) - 1.05) < 0.06)
    g_shell, _ = aep.gain(shell, P)
    assert g_shell == pytest.approx(g / 8, rel=0.3)


def test_ipp_gain_counts_frontier_voxels_and_the_weight_a_view_would_add():
    """A fully observed room with a wall at d_u in +x: each ray hitting it adds
    w_new / (w_new + w) with w_new = (d_u / r)^2: 0.5 for a frontal ray on weight 1 (less
    off-axis, where the range is longer), nothing on a wall already seen a thousand times;
    an unobserved voxel next to the wall (a frontier) adds 1 per ray through it."""
    ipp = IppPlanner(_setup(d_f=3.0))
    d_u = ipp.d_u
    wall = lambda p: np.abs(p[..., 0] - d_u - 0.05) < 0.05   # noqa: E731
    rays = round(ipp.hfov / math.radians(10)) * round(ipp.vfov / math.radians(10))
    g, yaw = ipp.gain(_map(observed=lambda p: np.ones(p.shape[:-1], bool), occupied=wall), P)
    assert abs(yaw) < math.radians(15)
    assert 0.3 * rays < g <= 0.5 * rays + 1e-9
    g_seen, _ = ipp.gain(_map(observed=lambda p: np.ones(p.shape[:-1], bool), occupied=wall,
                              weight=1000.0), P)
    assert g_seen == 0.0
    # the voxels in front of the wall unobserved: frontier voxels, passed by the rays
    front = lambda p: ~(np.abs(p[..., 0] - d_u + 0.05) < 0.05)   # noqa: E731
    g_front, _ = ipp.gain(_map(observed=front, occupied=wall), P)
    assert g_front >= g + 0.9 * rays


def test_ipp_gain_counts_only_the_target_volume():
    """The reference counts voxels in its target bounding volume only: a wall outside the
    target box adds nothing, the same wall inside it does."""
    ipp = IppPlanner(_setup(d_f=3.0))
    wall = lambda p: np.abs(p[..., 0] - ipp.d_u - 0.05) < 0.05   # noqa: E731
    vol = _map(observed=lambda p: np.ones(p.shape[:-1], bool), occupied=wall)
    g_all, _ = ipp.gain(vol, P)
    ipp.target_lo, ipp.target_hi = np.array([-5.0, -5.0, -5.0]), np.array([1.0, 5.0, 5.0])
    ipp._frontier = (None, None, None)
    g_out, _ = ipp.gain(vol, P)
    assert g_all > 0 and g_out == 0.0


def _request(vol, p, step=1):
    return PlanRequest(position=np.asarray(p, float), yaw=0.0, state=np.zeros(12), occupancy=vol,
                       model=None, keyframes=[], budget_left=10, step=step)


@pytest.mark.parametrize("cls", [AepPlanner, IppPlanner])
def test_each_baseline_steps_into_free_space_towards_the_unknown(cls):
    """Known empty space for x < 1, unknown beyond (for IPP, whose gain is the surface's, a
    wall patch there): a step moves along free, checked segments, its one view looks into
    the unknown (+x), and it uses no model."""
    patch = (lambda p: (np.abs(p[..., 0] - 1.55) < 0.06) & (np.abs(p[..., 1]) < 1.0)
             & (np.abs(p[..., 2]) < 1.0)) if cls is IppPlanner else None
    vol = _map(observed=lambda p: p[..., 0] < 1.0, occupied=patch)
    planner = cls(_setup(d_f=2.0))
    assert not planner.uses_model
    r = planner.plan(_request(vol, [-1.0, 0.0, 0.0]))
    assert r.status.startswith("ok") and len(r.views) == 1
    assert vol.segments_free(r.path[:-1], r.path[1:], 0.3).all()
    assert math.cos(r.views[0].yaw) > 0.5, r.views[0].yaw


def test_ipp_never_sends_the_vehicle_back_to_where_it_was():
    """After a segment is executed the old root keeps no gain of its own: its other
    branches are rewired into the new root's tree or hang from it, re-inserted as a
    ``visited`` node whose gain stays 0, so a step cannot fly back to the previous position
    for that position's sake: in a corridor, five steps visit five different places (the
    tree once re-scored the old root and oscillated between two nodes)."""
    wall = lambda p: (np.abs(p[..., 1]) > 1.2) & (np.abs(p[..., 2]) < 1.5)   # noqa: E731
    vol = _map(observed=lambda p: np.ones(p.shape[:-1], bool), occupied=wall, weight=1.0)
    planner = IppPlanner(_setup(d_f=3.0))
    p = np.array([0.0, 0.0, 0.0])
    visited = [p]
    for step in range(5):
        r = planner.plan(_request(vol, p, step + 1))
        assert r.status == "ok"
        at_old = [n for n in planner.nodes if np.linalg.norm(n.position - p) < 1e-9]
        assert all(n.visited and n.gain == 0.0 for n in at_old)
        p = r.path[-1]
        assert min(np.linalg.norm(p - q) for q in visited) > 0.4
        visited.append(p)
    # parents precede children, and every segment is free
    for i, n in enumerate(planner.nodes[1:], start=1):
        assert 0 <= n.parent < i
        assert planner.free_segment(vol, planner.nodes[n.parent].position, n.position)


@pytest.mark.parametrize("cls", [AepPlanner, IppPlanner])
def test_each_baseline_leaves_a_start_inside_inflated_space(cls):
    """The map can grow around the vehicle: a wall seen 0.2 m away puts it inside the
    inflation radius.  Every segment from there was blocked, the tree died and the mission
    ended early (IPP, cabin seed 1: 'the tree has no segment from here' at 19 of 28 views).
    A step must leave along empty voxels, away from the wall, and fly on from there."""
    wall = lambda p: (p[..., 0] > 0.0) & (p[..., 0] < 0.3) & (np.abs(p[..., 2]) < 2.0)   # noqa: E731
    vol = _map(observed=lambda p: p[..., 0] < 0.0, occupied=wall, weight=1.0)
    planner = cls(_setup(d_f=3.0))
    p = np.array([-0.2, 0.0, 0.0])
    assert not vol.free_at(p[None], planner.inflation)[0]
    r = planner.plan(_request(vol, p))
    assert r.status.startswith("ok") and len(r.views) == 1, r.status
    assert vol.segments_free(r.path[:-1], r.path[1:], 0.0).all()      # through empty voxels only
    assert r.path[-1][0] < p[0]                                       # away from the wall
    r2 = planner.plan(_request(vol, r.path[-1], step=2))
    assert r2.status.startswith("ok"), r2.status
