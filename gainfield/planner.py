"""The gain-field view path planner (Zeng et al., ICRA 2023, Sec. III-C/D, Algorithm 1) and
the variants of its Table I.  No Drake.

One planning step from the current position p_s:

1. sample N_loc locations in empty space of the inflated occupancy map within l_s of p_s
   (inside the flight volume); too few: widen the radius in steps up to the flight volume;
   none: status "no candidate views";
2. per location N_yaw x N_pitch directions (around the look-at-centre direction for object
   scenes, the full yaw circle indoors); keep the best 3 by the TSDF view cost (switch
   ``filter``);
3. information gain I_v = neural uncertainty sigma_v^2, times exp(-alpha |d_v - d_u|) when
   the TSDF's mean view depth d_v is outside [d_min, d_max], d_u = (d_min + d_max) / 2 and
   alpha = 2 / (d_max - d_min) (the paper writes alpha = -2 / (d_max - d_min), whose minus
   sign would make the factor grow away from the range; the decaying form is meant); a
   view that sees no surface in range gets d_v = d_far; best direction per location;
   gains divided by the step's maximum (to [0, 1]);
4. fit the gain field g_phi: position -> gain (switch ``gain_field``; without it every
   point the planner scores is a direct NeRF query of the look-at view there);
5. goal p_g = the best sampled view;
6. informative A* (switch ``planner``: "astar" or "rrt") with cost
   IP = f_d - lambda_gain f_d G (G = mean gain over the path's points; switch ``ip_cost``:
   plain length) and priority IP + lambda_rank h_d; where the search misses a goal, which
   lies in the vehicle's pocket of free voxels by step 1, the pocket's shortest chain of free
   voxels (``GainFieldPlanner.pocket_path``);
7. views on the path every l_view metres (none within l_view / 2 of the goal), plus the
   goal view, each with its best direction from the same gain pipeline.

Without ``filter`` (V2..V5) every direction of every location is scored with the NeRF.
V1 is NeurAR (Ran et al., RA-L 2023; its planner was never published: what follows is its
paper plus the planner bytecode its authors committed to the EVPP repository, and every
assumption is stated where it is made): candidates by sequential Monte Carlo in the
sampling ball and the ring [d_min, d_max] around the scene centre, the look-at direction
+-10 degrees, the neural uncertainty of Eq. 1 as the gain, and an RRT whose growth is biased
towards the high-gain samples (``neurar_rrt``); views on the path as above.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time

import numpy as np
import torch
import torch.nn as nn

from gainfield.camera import CameraModel, look_at, view_poses
from gainfield.planning import PlannerSetup, PlanRequest, StepResult, View, ViewPathPlanner
from gainfield.tsdf import EMPTY, OCCUPIED, TsdfVolume, ViewCostConfig

# Table I: the four switches, plus what makes V1 NeurAR.  ``filter`` is the paper's TSDF view
# filter alone: on, the top_k directions of each location by the TSDF view cost are scored
# with the NeRF; off, all n_yaw x n_pitch directions are (same locations, same directions:
# V5 is V6 without the filter and nothing else).  V1 is NeurAR (Ran et al., RA-L 2023), the
# paper's baseline: its own candidates (sequential Monte Carlo of look-at views,
# ``candidates="smc"``), its gain (the neural uncertainty of Eq. 1 alone,
# ``depth_weight=False``) and RRT under its gain-based cost with direct NeRF queries
# (``path_cost="neurar"``).  V2 = V1 with the IP cost of Eq. 5 inside the paper's pipeline
# (uniform candidates in empty space, Eq. 4's depth-weighted gain), V3 = V2 with A*,
# V4 / V5 = V2 / V3 querying g_phi instead of the NeRF, V6 = V5 with the filter.
VARIANTS = {
    "V1": dict(filter=False, gain_field=False, ip_cost=False, planner="rrt",
               candidates="smc", depth_weight=False, path_cost="neurar"),
    "V2": dict(filter=False, gain_field=False, ip_cost=True, planner="rrt"),
    "V3": dict(filter=False, gain_field=False, ip_cost=True, planner="astar"),
    "V4": dict(filter=False, gain_field=True, ip_cost=True, planner="rrt"),
    "V5": dict(filter=False, gain_field=True, ip_cost=True, planner="astar"),
    "V6": dict(filter=True, gain_field=True, ip_cost=True, planner="astar"),
}


@dataclasses.dataclass
class PlannerConfig:
    # Variant switches (Table I); see VARIANTS for V1..V6.
    filter: bool = True          # TSDF top-k filter of each location's directions, or score all
    gain_field: bool = True      # query g_phi, or the NeRF directly
    ip_cost: bool = True         # informative path cost, or plain length
    planner: str = "astar"       # "astar" or "rrt"
    # What V1 (NeurAR) changes besides the switches.
    candidates: str = "uniform"  # "uniform" in empty space x directions, or "smc" (NeurAR)
    depth_weight: bool = True    # Eq. 4's depth weight on the uncertainty, or Eq. 1 alone
    path_cost: str = "ip"        # "ip" (Eq. 5, or length with ip_cost off) or "neurar"
    # Sampling and gains.
    n_loc: int = 100
    l_s: float = 3.0
    n_yaw: int = 5
    n_pitch: int = 3
    yaw_range_deg: float = 20.0
    pitch_range_deg: float = 10.0
    full_yaw_circle: bool = False
    top_k: int = 3
    filter_rays: int = 200
    view_cost: ViewCostConfig = dataclasses.field(default_factory=ViewCostConfig)
    # The paper's R is 1000 rays a view; 400 here keeps T_SP near 0.4 s on 2 cores.  The
    # scenario's planner.uncertainty_rays (same default) is what a mission runs and records.
    uncertainty_rays: int = 400
    d_min: float = 2.5
    d_max: float = 4.5
    smc_rounds: int = 2
    widen_factor: float = 1.5
    min_free_fraction: float = 0.25  # fewer free voxels than this x n_loc: widen
    # Gain field g_phi (reference: 3-64-7x64-1, Adam 1e-3, 300 full-batch epochs, MSE).
    mlp_width: int = 64
    mlp_layers: int = 8
    mlp_epochs: int = 300
    mlp_lr: float = 1e-3
    # g_phi is fitted on all N_loc samples (the paper); how well it ranks views is measured
    # on this many further locations scored with the NeRF and never fitted (a diagnostic:
    # its time is reported apart and not counted in T_GP; 0: off).
    gain_check_samples: int = 20
    # Share of the N_loc samples g_phi is fitted on (1: all, the paper's; an ablation below 1
    # fits a random subset, drawn by its own generator so the mission's stays untouched).
    gain_fit_fraction: float = 1.0
    # Path.
    l_step: float = 0.2
    lambda_gain: float = 0.5
    lambda_rank: float = 1.5
    goal_tolerance: float = 0.5
    goal_attempts: int = 3           # goals tried in order of gain before settling for the nearest node
    inflation: float = 0.6
    l_view: float = 2.0
    max_expansions: int = 20000
    rrt_iterations: int = 3000
    rrt_goal_bias: float = 0.2
    rrt_neighbour_radius: float = 0.6
    seed: int = 0

    @staticmethod
    def variant(name: str, **overrides) -> "PlannerConfig":
        if name not in VARIANTS:
            raise ValueError(f"unknown variant '{name}'; expected one of {sorted(VARIANTS)}")
        return PlannerConfig(**{**VARIANTS[name], **overrides})

    @staticmethod
    def for_scene(scene, variant: str = "V6", **overrides) -> "PlannerConfig":
        p = scene.config.planning
        base = dict(l_s=p.l_s, n_yaw=p.n_yaw, n_pitch=p.n_pitch, yaw_range_deg=p.yaw_range_deg,
                    pitch_range_deg=p.pitch_range_deg, full_yaw_circle=p.full_yaw_circle,
                    d_min=p.d_min, d_max=p.d_max, l_step=p.l_step, goal_tolerance=p.goal_tolerance,
                    inflation=p.inflation, l_view=p.l_view,
                    rrt_neighbour_radius=3 * p.l_step)
        base.update(overrides)
        return PlannerConfig.variant(variant, **base)


class GainFieldMLP(nn.Module):
    """g_phi: position (normalised to [-1, 1] by the flight volume) -> gain."""

    def __init__(self, lo, hi, width: int = 64, layers: int = 8, seed: int = 0):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.register_buffer("lo", torch.tensor(np.asarray(lo, np.float32)))
        self.register_buffer("hi", torch.tensor(np.asarray(hi, np.float32)))
        dims = [3] + [width] * (layers - 1) + [1]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        with torch.no_grad():
            for layer in self.layers:
                bound = math.sqrt(6.0 / layer.in_features) / math.sqrt(2.0)
                layer.weight.uniform_(-bound, bound, generator=g)
                layer.bias.zero_()

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        x = 2.0 * (p - self.lo) / (self.hi - self.lo) - 1.0
        for layer in self.layers[:-1]:
            x = torch.relu(layer(x))
        return self.layers[-1](x)[:, 0]

    def fit(self, points: np.ndarray, gains: np.ndarray, epochs: int, lr: float) -> None:
        try:  # the fused kernel: a third less time for these 300 small steps on the CPU
            opt = torch.optim.Adam(self.parameters(), lr=lr, fused=True)
        except (RuntimeError, TypeError):
            opt = torch.optim.Adam(self.parameters(), lr=lr)
        x = torch.tensor(points, dtype=torch.float32)
        y = torch.tensor(gains, dtype=torch.float32)
        for _ in range(epochs):
            opt.zero_grad()
            loss = torch.mean((self(x) - y) ** 2)
            loss.backward()
            opt.step()

    @torch.no_grad()
    def predict(self, points: np.ndarray) -> np.ndarray:
        return self(torch.tensor(np.atleast_2d(points), dtype=torch.float32)).numpy().astype(float)


def fit_gain_field(points, gains, lo, hi, cfg: PlannerConfig):
    """g_phi fitted on all the samples (the paper's L2 fit, the same initial weights at
    every step as in the reference code)."""
    model = GainFieldMLP(lo, hi, cfg.mlp_width, cfg.mlp_layers, cfg.seed)
    model.fit(points, gains, cfg.mlp_epochs, cfg.mlp_lr)
    return model


def spearman(a, b) -> float:
    """Spearman rank correlation of two samples (NaN when either is constant)."""
    from scipy import stats

    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(stats.spearmanr(a, b).statistic)


def r_squared(pred, y) -> float:
    y = np.asarray(y, float)
    ss = float(np.sum((y - y.mean()) ** 2))
    return 1.0 - float(np.sum((np.asarray(pred) - y) ** 2)) / ss if ss > 0 else float("nan")


def depth_weight(d_v: np.ndarray, d_min: float, d_max: float) -> np.ndarray:
    """1 inside (d_min, d_max), else exp(-alpha |d_v - d_u|) with alpha = 2 / (d_max - d_min)."""
    d_v = np.asarray(d_v, float)
    d_u = 0.5 * (d_min + d_max)
    alpha = 2.0 / (d_max - d_min)
    inside = (d_v > d_min) & (d_v < d_max)
    return np.where(inside, 1.0, np.exp(-alpha * np.abs(d_v - d_u)))


class GainFieldPlanner(ViewPathPlanner):
    """The planning core: holds the configuration, the scene's frame data and a seeded
    generator; ``plan_step`` runs one step of Algorithm 1 (``plan``: the same through the
    planner interface of gainfield.planning)."""

    name = "gain field"
    uses_model = True

    def __init__(self, cfg: PlannerConfig, camera: CameraModel, flight_lo, flight_hi,
                 scene_center, d_far: float):
        import types

        self.cfg = cfg
        self.camera = camera
        # The interface's setup (from_setup replaces it with the mission's).
        self.setup = PlannerSetup(camera, np.asarray(flight_lo, float), np.asarray(flight_hi, float),
                                  np.asarray(scene_center, float),
                                  types.SimpleNamespace(inflation=cfg.inflation, l_step=cfg.l_step),
                                  float(d_far), cfg.full_yaw_circle, cfg.seed)
        self.lo = np.asarray(flight_lo, float)
        self.hi = np.asarray(flight_hi, float)
        self.center = np.asarray(scene_center, float)
        self.d_far = float(d_far)
        self.rng = np.random.default_rng(cfg.seed)
        self.steps_planned = 0
        self.filter_rays = TsdfVolume.view_rays(camera, cfg.filter_rays, seed=cfg.seed)

    # -- candidate locations -----------------------------------------------------------------
    def free_locations(self, vol: TsdfVolume, p_s: np.ndarray, radius: float) -> np.ndarray:
        """Centres of empty, inflated-free voxels within ``radius`` of p_s, inside the
        flight volume."""
        lo = np.maximum(self.lo, p_s - radius)
        hi = np.minimum(self.hi, p_s + radius)
        if np.any(hi < lo):
            return np.zeros((0, 3))
        i0, _ = vol.index_of(lo[None])
        i1, _ = vol.index_of(hi[None])
        i0 = np.clip(i0[0], 0, vol.dims - 1)
        i1 = np.clip(i1[0], 0, vol.dims - 1)
        grid = np.stack(np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(i0, i1)], indexing="ij"),
                        axis=-1).reshape(-1, 3)
        pts = vol.centers(grid)
        keep = (np.linalg.norm(pts - p_s, axis=1) <= radius) & np.all(pts >= self.lo, axis=1) \
            & np.all(pts <= self.hi, axis=1)
        pts = pts[keep]
        if not len(pts):
            return pts
        pts = pts[vol.free_at(pts, self.cfg.inflation)]
        reach = self.reachable_mask(vol, p_s)
        if reach is not None and len(pts):
            idx, inside = vol.index_of(pts)
            ok = np.zeros(len(pts), bool)
            ok[inside] = reach[idx[inside, 0], idx[inside, 1], idx[inside, 2]]
            pts = pts[ok]
        return pts

    def free_pockets(self, vol: TsdfVolume):
        """(free, labels): the voxels whose centre the vehicle may occupy (EMPTY, outside the
        blocked space at ``cfg.inflation``, inside the flight volume) and their pockets, the
        face-connected (6-neighbour) components.  Face-adjacent free centres are joined by a
        segment that lies in the two voxels, so a pocket holds a collision-free chain between
        any two of its voxels (:meth:`pocket_path`).  One labelling per map version."""
        from scipy import ndimage

        key = (id(vol), vol.version, tuple(self.lo), tuple(self.hi))
        if getattr(self, "_pockets", (None,))[0] != key:
            free = ~vol.inflated(self.cfg.inflation) & (vol.states() == EMPTY)
            for axis in range(3):   # voxel centres outside the flight volume are not free
                c = vol.origin[axis] + np.arange(vol.dims[axis]) * vol.voxel_size
                inside = (c >= self.lo[axis] - 1e-9) & (c <= self.hi[axis] + 1e-9)
                shape = [1, 1, 1]
                shape[axis] = -1
                free &= inside.reshape(shape)
            labels = ndimage.label(free, structure=ndimage.generate_binary_structure(3, 1))[0]
            self._pockets = (key, free, labels)
        return self._pockets[1], self._pockets[2]

    def pocket_entries(self, vol: TsdfVolume, p_s: np.ndarray) -> np.ndarray:
        """Voxel indices (K, 3) of the vehicle's pocket where it enters it: its own voxel
        when that is free; when it sits in blocked space (the map grew around it), the
        voxels of the nearest free voxel's pocket within inflation + 2 voxels, nearest
        first; empty when there is none."""
        _, labels = self.free_pockets(vol)
        idx, inside = vol.index_of(np.asarray(p_s, float)[None])
        if not inside[0]:
            return np.zeros((0, 3), int)
        i = idx[0]
        if labels[i[0], i[1], i[2]] > 0:
            return i[None]
        r = int(math.ceil(self.cfg.inflation / vol.voxel_size)) + 2
        lo_i = np.maximum(i - r, 0)
        hi_i = np.minimum(i + r + 1, vol.dims)
        window = labels[lo_i[0]:hi_i[0], lo_i[1]:hi_i[1], lo_i[2]:hi_i[2]]
        cand = np.argwhere(window > 0)
        if not len(cand):
            return np.zeros((0, 3), int)
        dist = np.linalg.norm(cand + lo_i - i, axis=1)
        same = window[tuple(cand.T)] == window[tuple(cand[np.argmin(dist)])]
        return cand[same][np.argsort(dist[same], kind="stable")] + lo_i

    def reachable_mask(self, vol: TsdfVolume, p_s: np.ndarray):
        """The vehicle's pocket of free space (:meth:`free_pockets`): where a goal can be
        reached.  A goal in another pocket (behind a wall, above a cupboard) cannot be, and
        sampling one cost the childroom 27 steps in place.  None when the vehicle has none
        (outside the map, or no free voxel near it)."""
        entries = self.pocket_entries(vol, p_s)
        if not len(entries):
            return None
        _, labels = self.free_pockets(vol)
        return labels == labels[tuple(entries[0])]

    def pocket_path(self, vol: TsdfVolume, p_s: np.ndarray, p_g: np.ndarray):
        """A collision-free path p_s -> p_g through the vehicle's pocket, or None when p_g's
        voxel lies outside it: the fallback when the search on its lattice misses a goal
        the candidate filter admitted (passages one voxel wide join voxels but admit no
        lattice edge; childroom seed 0 spent 4 steps so).  The shortest face-connected chain
        of free voxel centres (scikit-image's minimum-cost path), then shortened greedily
        to the farthest point each point reaches by a free segment.  From a start in
        blocked space, the first edge goes to the nearest entry voxel it may escape to
        (:func:`edges_free`) and is not shortened."""
        from skimage.graph import MCP_Geometric

        p_s, p_g = np.asarray(p_s, float), np.asarray(p_g, float)
        entries = self.pocket_entries(vol, p_s)
        if not len(entries):
            return None
        _, labels = self.free_pockets(vol)
        label = labels[tuple(entries[0])]
        g, inside = vol.index_of(p_g[None])
        if not inside[0] or labels[tuple(g[0])] != label:
            return None
        inf = self.cfg.inflation
        own, _ = vol.index_of(p_s[None])
        blocked_start = labels[tuple(own[0])] != label   # (pocket_entries: the own voxel first)
        if blocked_start:
            ok = edges_free(vol, np.repeat(p_s[None], len(entries), 0), vol.centers(entries), inf,
                            escape=np.ones(len(entries), bool))
            if not ok.any():
                return None
            entry = entries[int(np.argmax(ok))]
        else:
            entry = entries[0]
        pocket = labels == label
        box = np.argwhere(pocket)
        b0, b1 = box.min(axis=0), box.max(axis=0) + 1
        cost = np.where(pocket[b0[0]:b1[0], b0[1]:b1[1], b0[2]:b1[2]], 1.0, np.inf)
        mcp = MCP_Geometric(cost, fully_connected=False)
        mcp.find_costs([tuple(entry - b0)], [tuple(g[0] - b0)])
        chain = np.asarray(mcp.traceback(tuple(g[0] - b0))) + b0
        pts = np.vstack([p_s[None], vol.centers(chain), p_g[None]])
        keep = np.ones(len(pts), bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9
        pts = pts[keep]
        # Greedy shortening: from each kept point, the farthest later point in free line.
        path, i = [pts[0]], 0
        if blocked_start and len(pts) > 1:
            path.append(pts[1])
            i = 1
        while i < len(pts) - 1:
            later = pts[i + 1:]
            ok = vol.segments_free(np.repeat(pts[i][None], len(later), 0), later, inf)
            if not ok.any():
                return None  # (face-adjacent centres are always joined: not expected)
            i = i + 1 + int(np.flatnonzero(ok)[-1])
            path.append(pts[i])
        return np.array(path)

    def sample_locations(self, vol: TsdfVolume, p_s: np.ndarray):
        """(locations (N, 3), radius used); N = 0 when no empty space exists at all."""
        cfg = self.cfg
        radius = cfg.l_s
        max_radius = float(np.linalg.norm(self.hi - self.lo))
        while True:
            free = self.free_locations(vol, p_s, radius)
            if len(free) >= cfg.min_free_fraction * cfg.n_loc or radius >= max_radius:
                break
            radius = min(max_radius, radius * cfg.widen_factor)
        if len(free) == 0:
            return free, radius
        idx = self.rng.choice(len(free), size=cfg.n_loc, replace=len(free) < cfg.n_loc)
        # Jitter inside the voxel would leave the checked centre; keep centres.
        return free[idx], radius

    # -- directions and gains ----------------------------------------------------------------------
    def directions(self, p: np.ndarray) -> list[tuple[float, float]]:
        cfg = self.cfg
        yaw_c, pitch_c = look_at(p, self.center)
        if cfg.full_yaw_circle:
            yaws = [2 * math.pi * k / cfg.n_yaw for k in range(cfg.n_yaw)]
            pitch_c = 0.0
        else:
            yaws = yaw_c + np.radians(cfg.yaw_range_deg) * (np.linspace(-0.5, 0.5, cfg.n_yaw)
                                                            if cfg.n_yaw > 1 else np.zeros(1))
        pitches = pitch_c + np.radians(cfg.pitch_range_deg) * (np.linspace(-0.5, 0.5, cfg.n_pitch)
                                                               if cfg.n_pitch > 1 else np.zeros(1))
        return [(float(y), float(pt)) for y in yaws for pt in pitches]

    def view_gains(self, vol: TsdfVolume, nerf, views: list[View]) -> np.ndarray:
        """Raw information gain I_v of views: NeRF uncertainty (Eq. 1), times the depth
        weight of Eq. 4 unless ``depth_weight`` is off (V1, NeurAR's gain)."""
        if not views:
            return np.zeros(0)
        poses = _poses(views)
        u, w = nerf.uncertainty_pixels(self.camera, self.cfg.uncertainty_rays)
        rays = self.camera.pixel_rays(u, w)
        rc = vol.cast_rays_batch(poses, rays)
        ok = rc.hit & (rc.depth >= vol.d_near) & (rc.depth <= vol.d_far)
        n = ok.sum(axis=1)
        d_v = np.where(n > 0, np.where(ok, rc.depth, 0.0).sum(axis=1) / np.maximum(n, 1), self.d_far)
        sigma2 = nerf.view_uncertainty(self.camera, poses, depth_guesses=rc.depth,
                                       num_rays=self.cfg.uncertainty_rays)
        if not self.cfg.depth_weight:
            return sigma2
        return sigma2 * depth_weight(d_v, self.cfg.d_min, self.cfg.d_max)

    def best_directions(self, vol: TsdfVolume, nerf, locations: np.ndarray) -> list[View]:
        """Per location, the best direction: TSDF top-k (if filtering), then NeRF gain."""
        cfg = self.cfg
        candidates = [[View(p, y, pt) for y, pt in self.directions(p)] for p in locations]
        if cfg.filter and candidates and len(candidates[0]) > cfg.top_k:
            # The TSDF view cost of every direction of every location in one batch.
            flat = [v for vs in candidates for v in vs]
            costs, _ = vol.view_costs(_poses(flat), self.filter_rays, cfg.view_cost)
            k = 0
            for j, vs in enumerate(candidates):
                keep = np.argsort(costs[k:k + len(vs)])[::-1][:cfg.top_k]
                k += len(vs)
                candidates[j] = [vs[i] for i in sorted(keep)]
        flat = [v for vs in candidates for v in vs]
        gains = self.view_gains(vol, nerf, flat)
        best, k = [], 0
        for vs in candidates:
            g = gains[k:k + len(vs)]
            j = int(np.argmax(g))
            best.append(dataclasses.replace(vs[j], gain=float(g[j])))
            k += len(vs)
        return best

    def point_gain_direct(self, vol: TsdfVolume, nerf, points: np.ndarray) -> np.ndarray:
        """Direct NeRF gain of points: the look-at view at each (variants without g_phi)."""
        views = [View(p, *look_at(p, self.center)) for p in np.atleast_2d(points)]
        return self.view_gains(vol, nerf, views)

    # -- NeurAR (V1) ---------------------------------------------------------------------------
    def neurar_directions(self, p: np.ndarray) -> list[tuple[float, float]]:
        """NeurAR's directions at a location: the look-at yaw and +-10 degrees, the look-at
        pitch (indoor scenes, with no centre to look at: the scene's directions)."""
        if self.cfg.full_yaw_circle:
            return self.directions(p)
        yaw, pitch = look_at(p, self.center)
        return [(float(yaw + math.radians(d)), float(pitch)) for d in (-10.0, 0.0, 10.0)]

    def neurar_best(self, vol, nerf, locations: np.ndarray) -> list[View]:
        """Per location its best NeurAR direction by the gain (Eq. 1 for V1)."""
        candidates = [[View(p, y, pt) for y, pt in self.neurar_directions(p)] for p in locations]
        gains = self.view_gains(vol, nerf, [v for vs in candidates for v in vs])
        best, k = [], 0
        for vs in candidates:
            g = gains[k:k + len(vs)]
            j = int(np.argmax(g))
            best.append(dataclasses.replace(vs[j], gain=float(g[j])))
            k += len(vs)
        return best

    def in_ring(self, pts: np.ndarray) -> np.ndarray:
        """NeurAR's spherical ring: distance to the scene centre in [d_min, d_max] (object
        scenes; indoors, as the paper did for the childroom, all of empty space)."""
        if self.cfg.full_yaw_circle:
            return np.ones(len(pts), bool)
        d = np.linalg.norm(pts - self.center, axis=1)
        return (d >= self.cfg.d_min) & (d <= self.cfg.d_max)

    def smc_locations(self, vol: TsdfVolume, nerf, p_s: np.ndarray):
        """NeurAR's candidates: ``n_loc`` particles uniform in the empty space of the
        sampling ball inside the ring (the whole ball when the ring holds too few free
        voxels), each its best of the three NeurAR directions; ``smc_rounds`` rounds of
        NeurAR's resampling, re-scored each round: 30% the best particles jittered by 0.1
        voxel, 50% drawn by weight jittered by 0.5 voxel (its code's 0.01 m and 0.05 m at
        0.1 m voxels), 20% fresh uniform ones.  (The committed bytecode runs 0 rounds; the
        paper describes SMC, so 2 rounds are the default.)  Returns (locations, views,
        radius)."""
        cfg = self.cfg
        radius = cfg.l_s
        max_radius = float(np.linalg.norm(self.hi - self.lo))
        while True:
            free = self.free_locations(vol, p_s, radius)
            ring = free[self.in_ring(free)]
            pool = ring if len(ring) >= cfg.min_free_fraction * cfg.n_loc else free
            if len(pool) >= cfg.min_free_fraction * cfg.n_loc or radius >= max_radius:
                break
            radius = min(max_radius, radius * cfg.widen_factor)
        if len(pool) == 0:
            return pool, [], radius
        locs = pool[self.rng.choice(len(pool), size=cfg.n_loc, replace=len(pool) < cfg.n_loc)]
        views = self.neurar_best(vol, nerf, locs)
        voxel = vol.voxel_size
        for _ in range(cfg.smc_rounds):
            g = np.array([v.gain for v in views])
            order = np.argsort(-g, kind="stable")
            n = len(locs)
            n_top, n_w = int(0.3 * n), int(0.5 * n)
            top = locs[order[:n_top]] + self.rng.normal(0, 0.1 * voxel, (n_top, 3))
            w = g / g.sum() if g.sum() > 0 else np.full(n, 1.0 / n)
            pick = self.rng.choice(n, size=n_w, p=w)
            weighted = locs[pick] + self.rng.normal(0, 0.5 * voxel, (n_w, 3))
            fresh = pool[self.rng.choice(len(pool), size=n - n_top - n_w)]
            moved = np.vstack([top, weighted, fresh])
            source = np.concatenate([locs[order[:n_top]], locs[pick], fresh])
            ok = (vol.free_at(moved, cfg.inflation) & (np.linalg.norm(moved - p_s, axis=1) <= radius)
                  & _in_bounds(moved, self.lo, self.hi))
            locs = np.where(ok[:, None], moved, source)
            views = self.neurar_best(vol, nerf, locs)
        return locs, views, radius

    # -- one step ---------------------------------------------------------------------------------
    @classmethod
    def from_setup(cls, setup: PlannerSetup, variant: str = "V6") -> "GainFieldPlanner":
        """The variant ``variant`` of Table I for a mission (gainfield.planning)."""
        o = setup.options
        overrides = {} if o is None else dict(
            n_loc=o.n_loc, top_k=o.top_k, filter_rays=o.filter_rays, uncertainty_rays=o.uncertainty_rays,
            mlp_width=o.mlp_width, mlp_layers=o.mlp_layers, mlp_epochs=o.mlp_epochs,
            lambda_gain=o.lambda_gain, lambda_rank=o.lambda_rank, max_expansions=o.max_expansions,
            gain_check_samples=o.gain_check_samples, gain_fit_fraction=o.gain_fit_fraction)
        cfg = PlannerConfig.for_scene(setup.scene, variant, seed=setup.seed, **overrides) \
            if setup.scene is not None else PlannerConfig.variant(variant, seed=setup.seed, **overrides)
        planner = cls(cfg, setup.camera, setup.flight_lo, setup.flight_hi, setup.scene_center, setup.d_far)
        planner.setup = setup
        planner.name = variant
        return planner

    def plan(self, request: PlanRequest) -> StepResult:
        return self.plan_step(request.occupancy, request.model, request.position)

    def plan_step(self, vol: TsdfVolume, nerf, p_s: np.ndarray) -> StepResult:
        cfg = self.cfg
        p_s = np.asarray(p_s, float)
        self.steps_planned += 1
        t0 = time.perf_counter()
        if cfg.candidates == "smc":
            locs, best, radius = self.smc_locations(vol, nerf, p_s)
        elif cfg.candidates == "uniform":
            locs, radius = self.sample_locations(vol, p_s)
            best = self.best_directions(vol, nerf, locs) if len(locs) else []
        else:
            raise ValueError(f"PlannerConfig.candidates must be 'uniform' or 'smc', got '{cfg.candidates}'")
        if len(locs) == 0:
            return StepResult("no candidate views", np.array([p_s]), [], timing={
                "T_s": time.perf_counter() - t0, "T_train": 0.0, "T_query": 0.0,
                "T_planner": 0.0, "T_SP": 0.0}, radius_used=radius)
        raw = np.array([v.gain for v in best])
        norm = raw / raw.max() if raw.max() > 0 else np.zeros_like(raw)
        best = [dataclasses.replace(v, gain=float(g)) for v, g in zip(best, norm)]
        T_s = time.perf_counter() - t0

        t1 = time.perf_counter()
        extra = {}
        if cfg.gain_field:
            fit = slice(None)
            if cfg.gain_fit_fraction < 1.0:
                n_fit = max(2, int(round(cfg.gain_fit_fraction * len(locs))))
                fit = np.random.default_rng([cfg.seed, self.steps_planned, 11]).permutation(len(locs))[:n_fit]
            model = fit_gain_field(locs[fit], norm[fit], self.lo, self.hi, cfg)
            gain_fn = lambda pts: np.clip(model.predict(pts), 0.0, 1.0)  # noqa: E731
        else:
            scale = raw.max() if raw.max() > 0 else 1.0
            gain_fn = lambda pts: np.clip(self.point_gain_direct(vol, nerf, pts) / scale, 0.0, 1.0)  # noqa: E731
        T_train = time.perf_counter() - t1
        T_diag = 0.0
        if cfg.gain_field:
            t = time.perf_counter()
            extra = self.gain_field_check(vol, nerf, p_s, radius, model, locs, norm, raw.max())
            T_diag = time.perf_counter() - t
        r2 = extra.get("gphi_r2_heldout", float("nan"))

        counter = _QueryCounter(gain_fn)
        t2 = time.perf_counter()
        if cfg.planner not in ("astar", "rrt"):
            raise ValueError(f"unknown planner '{cfg.planner}'; expected 'astar' or 'rrt'")
        # The best view first; if no path reaches it, the next best ones (at most
        # cfg.goal_attempts in all), so one unreachable goal cannot keep the vehicle in place.
        expansions = 0
        tried = None
        space = None
        if cfg.path_cost == "neurar":
            # NeurAR's sample space for the tree: the best 80% of the candidates.
            space = locs[np.argsort(-norm, kind="stable")[:max(1, int(0.8 * len(locs)))]]
        for rank, k in enumerate(np.argsort(-norm, kind="stable")[:max(1, cfg.goal_attempts)]):
            goal = best[int(k)]
            if space is not None:
                path, reached, n = neurar_rrt(vol, p_s, goal.position, space, cfg, self.lo, self.hi,
                                              self.rng)
            elif cfg.planner == "astar":
                path, reached, n = informative_astar(vol, p_s, goal.position, counter, cfg,
                                                     self.lo, self.hi)
            else:
                path, reached, n = informative_rrt(vol, p_s, goal.position, counter, cfg,
                                                   self.lo, self.hi, self.rng)
            expansions += n
            fallback = False
            if not reached:
                # The filter admitted the goal (it lies in the vehicle's pocket), so a chain
                # of free voxels reaches it even where the search's lattice has no edge.
                chain = self.pocket_path(vol, p_s, goal.position)
                if chain is not None:
                    path, reached, fallback = chain, True, True
            if tried is None:
                tried = (goal, path, reached, fallback)
            if reached:
                tried = (goal, path, reached, fallback)
                break
        goal, path, reached, fallback = tried
        goal_rank = rank if reached else 0
        T_search = time.perf_counter() - t2
        T_query = counter.seconds
        T_planner = max(0.0, T_search - T_query)

        t3 = time.perf_counter()
        views = self.views_on_path(vol, nerf, path, goal, reached)
        T_views = time.perf_counter() - t3
        if not reached:
            status = "goal unreachable: planned to the nearest reachable node"
        else:
            notes = ([f"goal was the {goal_rank + 1}. best view (no path to the better ones)"]
                     if goal_rank else []) + (["through the free-voxel chain (the search missed it)"]
                                              if fallback else [])
            status = "ok: " + "; ".join(notes) if notes else "ok"
        # T_SP is the paper's single-step path planning time (fit, queries, search); T_views
        # (the directions of the path's views) and T_s complete the step's planning time.
        timing = {"T_s": T_s, "T_train": T_train, "T_query": T_query, "T_planner": T_planner,
                  "T_SP": T_train + T_query + T_planner, "T_views": T_views, "T_diagnostics": T_diag}
        return StepResult(status, path, views, locs, norm, best, goal, r2, timing,
                          counter.count, expansions, reached, radius, extra=extra)

    def gain_field_check(self, vol, nerf, p_s, radius, model, locs, norm, scale) -> dict:
        """How well g_phi ranks views it was not fitted on: ``gain_check_samples`` further
        locations in the same sampling ball, scored like the samples (best direction, NeRF
        gain, the step's normalisation), against g_phi's prediction.  Its generator is its
        own (seeded by the step), so the check never changes the mission."""
        cfg = self.cfg
        out = {"gphi_spearman_fit": spearman(model.predict(locs), norm)}
        if cfg.gain_check_samples <= 0:
            return out
        rng = np.random.default_rng([cfg.seed, self.steps_planned, 7])
        free = self.free_locations(vol, p_s, radius)
        if len(free) < 3:
            return out
        pts = free[rng.choice(len(free), size=min(cfg.gain_check_samples, len(free)), replace=False)]
        views = self.best_directions(vol, nerf, pts)
        y = np.array([v.gain for v in views]) / (scale if scale > 0 else 1.0)
        pred = model.predict(pts)
        out.update(gphi_spearman_heldout=spearman(pred, y), gphi_r2_heldout=r_squared(pred, y),
                   gphi_checked=len(pts))
        return out

    def views_on_path(self, vol, nerf, path: np.ndarray, goal: View, reached: bool) -> list[View]:
        cfg = self.cfg
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1) if len(path) > 1 else np.zeros(0)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        total = s[-1]
        picks = []
        k = 1
        while k * cfg.l_view < total - 0.5 * cfg.l_view - 1e-6:   # more than l_view / 2 from the goal
            target = k * cfg.l_view
            i = int(np.searchsorted(s, target))
            picks.append(i)
            k += 1
        locs = [path[i] for i in picks]
        best = self.neurar_best if self.cfg.candidates == "smc" else self.best_directions
        views = best(vol, nerf, np.array(locs)) if locs else []
        end = path[-1]
        if reached and np.linalg.norm(end - goal.position) < 1e-9:
            views.append(goal)
        else:
            views += best(vol, nerf, end[None])
        return views


def _poses(views: list[View]) -> np.ndarray:
    return view_poses([v.position for v in views], [v.yaw for v in views], [v.pitch for v in views])


class _QueryCounter:
    """Wraps a gain function, counting queried points and the time spent in it."""

    def __init__(self, fn):
        self.fn = fn
        self.count = 0
        self.seconds = 0.0

    def __call__(self, pts):
        pts = np.atleast_2d(pts)
        t = time.perf_counter()
        out = self.fn(pts)
        self.seconds += time.perf_counter() - t
        self.count += len(pts)
        return out


_NEIGHBOURS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                        if (i, j, k) != (0, 0, 0)], float)


def _no_deeper(vol: TsdfVolume, a: np.ndarray, b: np.ndarray, inflation: float) -> np.ndarray:
    """For escape edges a[k] -> b[k]: True where b lies no deeper than a in either part of
    the blocked space (:meth:`TsdfVolume.margins`: occupied space's inflation, unobserved
    space's margin) and does not enter a part that a is outside of."""
    ok = vol.index_of(np.atleast_2d(b))[1]     # never out of the map
    for ma, mb in zip(vol.margins(inflation, points=a), vol.margins(inflation, points=b)):
        ok &= mb >= np.minimum(ma, 0.0) - 1e-9
    return ok


def edges_free(vol: TsdfVolume, a: np.ndarray, b: np.ndarray, inflation: float,
                escape: np.ndarray | None = None) -> np.ndarray:
    """Free edges a[k] -> b[k] at ``inflation``; where ``escape[k]`` (an edge from a node
    inside inflated space: the map can grow around the vehicle), free through empty voxels
    alone and never deeper into the inflation of occupied space or the margin of unobserved
    space, nor into one it is outside of (as A* leaves such a start)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    out = vol.segments_free(a, b, inflation)
    if escape is not None and np.any(escape):
        k = np.flatnonzero(escape)
        out[k] = vol.segments_free(a[k], b[k], 0.0) & _no_deeper(vol, a[k], b[k], inflation)
    return out


def _in_bounds(pts, lo, hi):
    return np.all((pts >= lo - 1e-9) & (pts <= hi + 1e-9), axis=1)


def informative_astar(vol: TsdfVolume, p_s, p_g, gain, cfg: PlannerConfig, lo, hi):
    """Informative A* on the 26-connected lattice p_s + l_step * Z^3 over inflated-empty
    space; every edge is checked as a segment.  Returns (path (P, 3), reached, expansions).

    Node cost IP = L - lambda_gain L G with L the path length from p_s and G the mean gain
    over the path's nodes (start excluded); with ``ip_cost`` off, IP = L.  Priority
    IP + lambda_rank |p - p_g|.  A node's length and gain sum change only when it is
    re-parented (a strictly better IP through an expanded node); closed nodes are never
    expanded again.  The goal is reached within ``goal_tolerance`` (and a free segment to
    p_g); failing that, the path goes to the expanded node nearest the goal.
    """
    p_s, p_g = np.asarray(p_s, float), np.asarray(p_g, float)
    step = cfg.l_step
    # A goal off the lattice can be up to half a cell diagonal from every node.
    tolerance = max(cfg.goal_tolerance, 0.5 * math.sqrt(3.0) * step + 1e-9)
    lam_g = cfg.lambda_gain if cfg.ip_cost else 0.0
    start = (0, 0, 0)
    pos = lambda key: p_s + step * np.asarray(key, float)  # noqa: E731
    length = {start: 0.0}
    gsum = {start: 0.0}
    count = {start: 0}
    parent = {start: None}
    closed = set()
    heap = [(cfg.lambda_rank * float(np.linalg.norm(p_s - p_g)), 0, start)]
    tie = 0
    best_key, best_dist = start, float(np.linalg.norm(p_s - p_g))
    expansions = 0
    reached_key = None

    def ip(L, G):
        return L - lam_g * L * G

    while heap and expansions < cfg.max_expansions:
        _, _, key = heapq.heappop(heap)
        if key in closed:
            continue
        closed.add(key)
        expansions += 1
        p = pos(key)
        dist = float(np.linalg.norm(p - p_g))
        if dist < best_dist:
            best_key, best_dist = key, dist
        if dist <= tolerance and vol.segments_free(p[None], p_g[None], cfg.inflation)[0]:
            reached_key = key
            break
        nbr_keys = [tuple(int(a) for a in np.asarray(key) + n) for n in _NEIGHBOURS.astype(int)]
        nbr_keys = [k for k in nbr_keys if k not in closed]
        if not nbr_keys:
            continue
        pts = np.array([pos(k) for k in nbr_keys])
        inside = _in_bounds(pts, lo, hi)
        free = np.zeros(len(pts), bool)
        # A node inside inflated space (only the start and the escape path from it: the map
        # can grow around the vehicle) may leave along edges through empty voxels alone.
        radius = cfg.inflation if vol.free_at(p[None], cfg.inflation)[0] else 0.0
        if inside.any():
            free[inside] = vol.segments_free(np.repeat(p[None], inside.sum(), 0), pts[inside],
                                             radius)
            if radius == 0.0:  # ... but never deeper in (nor into the other margin)
                free[inside] &= _no_deeper(vol, np.repeat(p[None], inside.sum(), 0), pts[inside],
                                           cfg.inflation)
        if not free.any():
            continue
        cand = [k for k, f in zip(nbr_keys, free) if f]
        cpts = pts[free]
        g = gain(cpts) if lam_g > 0 else np.zeros(len(cand))
        for k, q, gq in zip(cand, cpts, g):
            L = length[key] + float(np.linalg.norm(q - p))
            S = gsum[key] + float(gq)
            C = count[key] + 1
            new_ip = ip(L, S / C)
            if k in length and new_ip >= ip(length[k], gsum[k] / max(count[k], 1)):
                continue  # not better: the stored length and gain stay as they are
            length[k], gsum[k], count[k], parent[k] = L, S, C, key
            tie += 1
            heapq.heappush(heap, (new_ip + cfg.lambda_rank * float(np.linalg.norm(q - p_g)), tie, k))
    end = reached_key if reached_key is not None else best_key
    keys = []
    while end is not None:
        keys.append(end)
        end = parent[end]
    path = np.array([pos(k) for k in reversed(keys)])
    if reached_key is not None:
        path = np.vstack([path, p_g[None]])
    return path, reached_key is not None, expansions


def informative_rrt(vol: TsdfVolume, p_s, p_g, gain, cfg: PlannerConfig, lo, hi, rng):
    """RRT from p_s with goal bias; a new node takes, among tree nodes within
    ``rrt_neighbour_radius`` with a free segment, the parent minimising its cost (path
    length, or the IP cost with ``ip_cost``).  Same segment checks as A*.  Returns
    (path, reached, iterations)."""
    p_s, p_g = np.asarray(p_s, float), np.asarray(p_g, float)
    lam_g = cfg.lambda_gain if cfg.ip_cost else 0.0
    nodes = [p_s]
    parent = [-1]
    length = [0.0]
    gsum = [0.0]
    count = [0]
    step = max(cfg.l_step, 0.5 * cfg.rrt_neighbour_radius)
    radius = max(cfg.l_s, float(np.linalg.norm(p_g - p_s))) * 1.5
    blocked = [not vol.free_at(p_s[None], cfg.inflation)[0]]   # per node: inside inflated space
    reached = -1
    it = 0
    for it in range(1, cfg.rrt_iterations + 1):
        if rng.random() < cfg.rrt_goal_bias:
            target = p_g
        else:
            target = p_s + rng.uniform(-radius, radius, 3)
            target = np.clip(target, lo, hi)
        arr = np.array(nodes)
        near_i, q = steer(arr, target, step)
        if q is None:
            continue
        if not _in_bounds(q[None], lo, hi)[0]:
            continue
        close = np.flatnonzero(np.linalg.norm(arr - q, axis=1) <= cfg.rrt_neighbour_radius)
        if near_i not in close:
            close = np.append(close, near_i)
        free = edges_free(vol, arr[close], np.repeat(q[None], len(close), 0), cfg.inflation,
                           np.array(blocked)[close])
        if not free.any():
            continue
        gq = float(gain(q[None])[0]) if lam_g > 0 else 0.0
        best, best_cost = -1, math.inf
        for i in close[free]:
            L = length[i] + float(np.linalg.norm(q - arr[i]))
            C = count[i] + 1
            cost = L - lam_g * L * (gsum[i] + gq) / C
            if cost < best_cost:
                best, best_cost = int(i), cost
        nodes.append(q)
        parent.append(best)
        blocked.append(not vol.free_at(q[None], cfg.inflation)[0])
        length.append(length[best] + float(np.linalg.norm(q - arr[best])))
        gsum.append(gsum[best] + gq)
        count.append(count[best] + 1)
        if np.linalg.norm(q - p_g) <= cfg.goal_tolerance and \
                vol.segments_free(q[None], p_g[None], cfg.inflation)[0]:
            reached = len(nodes) - 1
            break
    return tree_path(nodes, parent, reached, p_g), reached >= 0, it


def steer(nodes: np.ndarray, target: np.ndarray, step: float):
    """(index of the node nearest ``target``, the point ``step`` from it towards ``target``),
    or (index, None) when the target is on it."""
    i = int(np.argmin(np.linalg.norm(nodes - target, axis=1)))
    direction = target - nodes[i]
    dist = float(np.linalg.norm(direction))
    if dist < 1e-9:
        return i, None
    return i, nodes[i] + direction * min(1.0, step / dist)


def tree_path(nodes, parent, reached: int, p_g: np.ndarray) -> np.ndarray:
    """The root-to-node path of a tree (lists of positions and parent indices): to the
    node ``reached`` and on to the goal, or (``reached`` < 0) to the node nearest it."""
    end = reached if reached >= 0 else int(np.argmin(np.linalg.norm(np.array(nodes) - p_g, axis=1)))
    chain = []
    while end >= 0:
        chain.append(nodes[end])
        end = parent[end]
    path = np.array(chain[::-1])
    return np.vstack([path, p_g[None]]) if reached >= 0 else path


def neurar_rrt(vol: TsdfVolume, p_s, p_g, space: np.ndarray, cfg: PlannerConfig, lo, hi, rng):
    """NeurAR's tree (from the planner bytecode in the EVPP repository): plain RRT (nearest
    node, no rewiring) whose samples are the goal with probability 0.1, a point of the
    high-gain sample space ``space`` (jittered by half a voxel) with 0.8, else uniform in
    the sampling ball; steer ``max(l_step, 0.3 m x scene)``; reached within
    ``goal_tolerance``.  The gain shapes the tree through where it samples, not through
    an edge cost.  Same segment checks as the other planners (a start inside inflated
    space leaves it as A*'s does).  Returns (path, reached, iterations)."""
    p_s, p_g = np.asarray(p_s, float), np.asarray(p_g, float)
    nodes, parent = [p_s], [-1]
    step = max(cfg.l_step, 0.5 * cfg.rrt_neighbour_radius)
    radius = max(cfg.l_s, float(np.linalg.norm(p_g - p_s))) * 1.5
    blocked = [not vol.free_at(p_s[None], cfg.inflation)[0]]   # per node: inside inflated space
    reached, it = -1, 0
    for it in range(1, cfg.rrt_iterations + 1):
        u = rng.random()
        if u < 0.1:
            target = p_g
        elif u < 0.9 and len(space):
            target = space[rng.integers(len(space))] + rng.normal(0, 0.5 * vol.voxel_size, 3)
        else:
            target = np.clip(p_s + rng.uniform(-radius, radius, 3), lo, hi)
        arr = np.array(nodes)
        near_i, q = steer(arr, target, step)
        if q is None:
            continue
        if not _in_bounds(q[None], lo, hi)[0] or not edges_free(
                vol, arr[near_i], q, cfg.inflation, np.array([blocked[near_i]]))[0]:
            continue
        nodes.append(q)
        parent.append(near_i)
        blocked.append(not vol.free_at(q[None], cfg.inflation)[0])
        if np.linalg.norm(q - p_g) <= cfg.goal_tolerance and \
                vol.segments_free(q[None], p_g[None], cfg.inflation)[0]:
            reached = len(nodes) - 1
            break
    return tree_path(nodes, parent, reached, p_g), reached >= 0, it


def seed_views(p0: np.ndarray, center: np.ndarray, count: int, spread: float,
               lo: np.ndarray, hi: np.ndarray, free) -> list[tuple]:
    """``count`` views near p0 on an arc around the centre, looking at it; each kept only
    where ``free(points)`` says the vehicle may go."""
    r = float(np.linalg.norm(p0[:2] - center[:2]))
    a0 = math.atan2(p0[1] - center[1], p0[0] - center[0])
    out = []
    for k in range(count):
        da = (k - (count - 1) / 2.0) * spread / max(r, 1e-6)
        dz = (0.15 * spread) * ((k % 3) - 1)
        p = np.array([center[0] + r * math.cos(a0 + da), center[1] + r * math.sin(a0 + da),
                      p0[2] + dz])
        p = np.clip(p, lo, hi)
        if k == 0 or free(p[None])[0]:
            out.append((p, *look_at(p, center)))
    return out


def drop_collinear(path: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """The same polyline without its interior points that lie on a straight line with their
    neighbours (an A* path's lattice steps in one direction become one leg): the flown path
    is the planned one, with fewer stops."""
    if len(path) <= 2:
        return path
    keep = [0]
    for i in range(1, len(path) - 1):
        a, b = path[i] - path[keep[-1]], path[i + 1] - path[i]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na < tol or nb < tol:
            continue
        if np.linalg.norm(np.cross(a / na, b / nb)) > tol or np.dot(a, b) < 0:
            keep.append(i)
    keep.append(len(path) - 1)
    return path[keep]


def plan_from(result: StepResult, plan_id: int, budget_left: int, info: dict | None = None):
    """The Plan the tracker flies for a step's result: its views (at most ``budget_left``)
    as capture waypoints on the path, which is flown as planned (only collinear lattice
    points are merged; no method's path is straightened, so A* and RRT, or the IP cost and
    plain length, fly the paths they planned)."""
    from gainfield.control import Waypoint
    from gainfield.plan import Plan

    views = result.views[:budget_left]
    waypoints: list[Waypoint] = []
    path = np.asarray(result.path, float)
    # Cut the path at each view (nearest path point after the last cut).
    cursor = 0
    for v in views:
        d = np.linalg.norm(path[cursor:] - v.position, axis=1)
        k = cursor + int(np.argmin(d))
        piece = drop_collinear(np.vstack([path[cursor:k + 1], np.asarray(v.position, float)[None]]))
        for p in piece[1:-1]:
            waypoints.append(Waypoint(p, v.yaw, v.pitch, view=False))
        waypoints.append(Waypoint(np.asarray(v.position, float), v.yaw, v.pitch, view=True))
        cursor = k
    return Plan(plan_id, waypoints, result.status, dict(info or {}))
