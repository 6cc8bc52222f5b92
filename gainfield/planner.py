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
   plain length) and priority IP + lambda_rank h_d;
7. views on the path every l_view metres (none within l_view / 2 of the goal), plus the
   goal view, each with its best direction from the same gain pipeline.

Without ``filter`` (V1..V5) the candidates come from NeurAR's sequential Monte Carlo
scheme instead.  NeurAR's planner is not public; assumed here: particles start uniform in
the empty space of the sampling ball, each a view looking at the scene centre with a
random yaw offset within +-10 degrees (NeurAR's "20-degree yaw bias"), are weighted by
their NeRF gain, resampled systematically and jittered by l_s / 6 for ``smc_rounds``
rounds; the goal is the best particle.  V1 adds RRT, plain length and direct NeRF
queries.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time

import numpy as np
import torch
import torch.nn as nn

from gainfield.camera import CameraModel, look_at, view_pose
from gainfield.tsdf import EMPTY, OCCUPIED, TsdfVolume, ViewCostConfig

# Table I: the four switches.  ``filter`` is the paper's TSDF-based view sampling and
# filtering as a whole: on, candidates are sampled uniformly in empty space and their
# directions pre-selected by the TSDF view cost; off, NeurAR's sequential Monte Carlo
# candidates (look-at views) scored by the NeRF alone.
VARIANTS = {
    "V1": dict(filter=False, gain_field=False, ip_cost=False, planner="rrt"),
    "V2": dict(filter=False, gain_field=False, ip_cost=True, planner="rrt"),
    "V3": dict(filter=False, gain_field=False, ip_cost=True, planner="astar"),
    "V4": dict(filter=False, gain_field=True, ip_cost=True, planner="rrt"),
    "V5": dict(filter=False, gain_field=True, ip_cost=True, planner="astar"),
    "V6": dict(filter=True, gain_field=True, ip_cost=True, planner="astar"),
}


@dataclasses.dataclass
class PlannerConfig:
    # Variant switches (Table I); see VARIANTS for V1..V6.
    filter: bool = True          # TSDF sampling + top-k filter, or NeurAR's SMC candidates
    gain_field: bool = True      # query g_phi, or the NeRF directly
    ip_cost: bool = True         # informative path cost, or plain length
    planner: str = "astar"       # "astar" or "rrt"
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
    holdout_fraction: float = 0.2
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


@dataclasses.dataclass
class View:
    position: np.ndarray
    yaw: float
    pitch: float
    gain: float = 0.0


@dataclasses.dataclass
class StepResult:
    """What one planning step produced, with its timing (wall seconds)."""

    status: str
    path: np.ndarray                      # (P, 3) positions from p_s to the goal
    views: list                           # View objects along the path, goal last
    samples: np.ndarray = None            # (N, 3) sampled locations
    sample_gains: np.ndarray = None       # (N,) normalised gains of their best direction
    sample_views: list = None             # best View per sample
    goal: View | None = None
    fit_r2: float = float("nan")
    timing: dict = dataclasses.field(default_factory=dict)
    n_query: int = 0
    expansions: int = 0
    reached_goal: bool = False
    radius_used: float = 0.0

    def path_length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.path, axis=0), axis=1))) if len(self.path) > 1 else 0.0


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


def fit_gain_field(points, gains, lo, hi, cfg: PlannerConfig, rng: np.random.Generator):
    """Fits g_phi on (1 - holdout) of the samples; returns it and R^2 on the rest."""
    n = len(points)
    order = rng.permutation(n)
    n_hold = int(round(cfg.holdout_fraction * n)) if n >= 10 else 0
    hold, train = order[:n_hold], order[n_hold:]
    model = GainFieldMLP(lo, hi, cfg.mlp_width, cfg.mlp_layers, cfg.seed)
    model.fit(points[train], gains[train], cfg.mlp_epochs, cfg.mlp_lr)
    r2 = float("nan")
    if n_hold >= 2:
        pred = model.predict(points[hold])
        y = gains[hold]
        ss = float(np.sum((y - y.mean()) ** 2))
        r2 = 1.0 - float(np.sum((pred - y) ** 2)) / ss if ss > 0 else float("nan")
    return model, r2


def depth_weight(d_v: np.ndarray, d_min: float, d_max: float) -> np.ndarray:
    """1 inside (d_min, d_max), else exp(-alpha |d_v - d_u|) with alpha = 2 / (d_max - d_min)."""
    d_v = np.asarray(d_v, float)
    d_u = 0.5 * (d_min + d_max)
    alpha = 2.0 / (d_max - d_min)
    inside = (d_v > d_min) & (d_v < d_max)
    return np.where(inside, 1.0, np.exp(-alpha * np.abs(d_v - d_u)))


class GainFieldPlanner:
    """The planning core: holds the configuration, the scene's frame data and a seeded
    generator; ``plan_step`` runs one step of Algorithm 1."""

    def __init__(self, cfg: PlannerConfig, camera: CameraModel, flight_lo, flight_hi,
                 scene_center, d_far: float):
        self.cfg = cfg
        self.camera = camera
        self.lo = np.asarray(flight_lo, float)
        self.hi = np.asarray(flight_hi, float)
        self.center = np.asarray(scene_center, float)
        self.d_far = float(d_far)
        self.rng = np.random.default_rng(cfg.seed)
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

    def reachable_mask(self, vol: TsdfVolume, p_s: np.ndarray):
        """Voxels of the inflated-free empty space connected (26-neighbours) to the vehicle:
        where a goal can be reached.  A goal in another pocket of free space (behind a wall,
        above a cupboard) cannot be, and sampling one cost the childroom 27 steps in place.
        When the vehicle sits in inflated space (the map grew around it), the pocket of the
        nearest free voxel within inflation + 2 voxels; None when there is none."""
        from scipy import ndimage

        # One labelling per map version (the widening loop asks again with the same map).
        if getattr(self, "_labels", (None,))[0] != (id(vol), vol.version):
            free = ~vol.inflated(self.cfg.inflation) & (vol.states() == EMPTY)
            self._labels = ((id(vol), vol.version),
                            ndimage.label(free, structure=np.ones((3, 3, 3), bool))[0])
        labels = self._labels[1]
        idx, inside = vol.index_of(np.asarray(p_s, float)[None])
        if not inside[0]:
            return None
        i = idx[0]
        label = labels[i[0], i[1], i[2]]
        if label == 0:
            r = int(math.ceil(self.cfg.inflation / vol.voxel_size)) + 2
            lo_i = np.maximum(i - r, 0)
            hi_i = np.minimum(i + r + 1, vol.dims)
            window = labels[lo_i[0]:hi_i[0], lo_i[1]:hi_i[1], lo_i[2]:hi_i[2]]
            cand = np.argwhere(window > 0)
            if not len(cand):
                return None
            nearest = cand[np.argmin(np.linalg.norm(cand + lo_i - i, axis=1))]
            label = window[tuple(nearest)]
        return labels == label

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
        """Raw information gain I_v of views: NeRF uncertainty x depth weight."""
        if not views:
            return np.zeros(0)
        poses = [view_pose(v.position, v.yaw, v.pitch) for v in views]
        u, w = nerf.uncertainty_pixels(self.camera, self.cfg.uncertainty_rays)
        rays = self.camera.pixel_rays(u, w)
        guesses, d_v = [], []
        for X in poses:
            rc = vol.cast_rays(X, rays)
            guesses.append(rc.depth)
            ok = rc.hit & (rc.depth >= vol.d_near) & (rc.depth <= vol.d_far)
            d_v.append(rc.depth[ok].mean() if ok.any() else self.d_far)
        sigma2 = nerf.view_uncertainty(self.camera, poses, depth_guesses=np.array(guesses),
                                       num_rays=self.cfg.uncertainty_rays)
        return sigma2 * depth_weight(np.array(d_v), self.cfg.d_min, self.cfg.d_max)

    def best_directions(self, vol: TsdfVolume, nerf, locations: np.ndarray) -> list[View]:
        """Per location, the best direction: TSDF top-k (if filtering), then NeRF gain."""
        cfg = self.cfg
        candidates: list[list[View]] = []
        for p in locations:
            dirs = self.directions(p)
            views = [View(p, y, pt) for y, pt in dirs]
            if cfg.filter and len(views) > cfg.top_k:
                costs = [vol.view_cost(view_pose(p, y, pt), self.filter_rays, cfg.view_cost)[0]
                         for y, pt in dirs]
                keep = np.argsort(costs)[::-1][:cfg.top_k]
                views = [views[k] for k in sorted(keep)]
            candidates.append(views)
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

    def _lookat_view(self, p: np.ndarray) -> View:
        yaw, pitch = look_at(p, self.center)
        return View(p, yaw + math.radians(self.rng.uniform(-10.0, 10.0)), pitch)

    def smc_locations(self, vol: TsdfVolume, nerf, p_s: np.ndarray):
        cfg = self.cfg
        locs, radius = self.sample_locations(vol, p_s)
        if len(locs) == 0:
            return locs, [], radius
        views = [self._lookat_view(p) for p in locs]
        for _ in range(cfg.smc_rounds):
            g = self.view_gains(vol, nerf, views)
            w = g / g.sum() if g.sum() > 0 else np.full(len(g), 1.0 / len(g))
            positions = (self.rng.random() + np.arange(len(w))) / len(w)
            idx = np.minimum(np.searchsorted(np.cumsum(w), positions), len(w) - 1)
            moved = locs[idx] + self.rng.normal(0, cfg.l_s / 6.0, size=locs.shape)
            # A moved sample stays free, within the radius and inside the flight volume (before,
            # samples could drift below its floor: a --quick V5 cabin mission flew into the ground).
            ok = (vol.free_at(moved, cfg.inflation) & (np.linalg.norm(moved - p_s, axis=1) <= radius)
                  & _in_bounds(moved, self.lo, self.hi))
            locs = np.where(ok[:, None], moved, locs[idx])
            views = [self._lookat_view(p) for p in locs]
        g = self.view_gains(vol, nerf, views)
        return locs, [dataclasses.replace(v, gain=float(x)) for v, x in zip(views, g)], radius

    # -- one step ---------------------------------------------------------------------------------
    def plan_step(self, vol: TsdfVolume, nerf, p_s: np.ndarray) -> StepResult:
        cfg = self.cfg
        p_s = np.asarray(p_s, float)
        t0 = time.perf_counter()
        if not cfg.filter:
            locs, best, radius = self.smc_locations(vol, nerf, p_s)
        else:
            locs, radius = self.sample_locations(vol, p_s)
            best = self.best_directions(vol, nerf, locs) if len(locs) else []
        if len(locs) == 0:
            return StepResult("no candidate views", np.array([p_s]), [], timing={
                "T_s": time.perf_counter() - t0, "T_train": 0.0, "T_query": 0.0,
                "T_planner": 0.0, "T_SP": 0.0}, radius_used=radius)
        raw = np.array([v.gain for v in best])
        norm = raw / raw.max() if raw.max() > 0 else np.zeros_like(raw)
        best = [dataclasses.replace(v, gain=float(g)) for v, g in zip(best, norm)]
        T_s = time.perf_counter() - t0

        t1 = time.perf_counter()
        r2 = float("nan")
        if cfg.gain_field:
            model, r2 = fit_gain_field(locs, norm, self.lo, self.hi, cfg, self.rng)
            gain_fn = lambda pts: np.clip(model.predict(pts), 0.0, 1.0)  # noqa: E731
        else:
            scale = raw.max() if raw.max() > 0 else 1.0
            gain_fn = lambda pts: np.clip(self.point_gain_direct(vol, nerf, pts) / scale, 0.0, 1.0)  # noqa: E731
        T_train = time.perf_counter() - t1

        counter = _QueryCounter(gain_fn)
        t2 = time.perf_counter()
        if cfg.planner not in ("astar", "rrt"):
            raise ValueError(f"unknown planner '{cfg.planner}'; expected 'astar' or 'rrt'")
        # The best view first; if no path reaches it, the next best ones (at most
        # cfg.goal_attempts in all), so one unreachable goal cannot keep the vehicle in place.
        expansions = 0
        tried = None
        for rank, k in enumerate(np.argsort(-norm, kind="stable")[:max(1, cfg.goal_attempts)]):
            goal = best[int(k)]
            if cfg.planner == "astar":
                path, reached, n = informative_astar(vol, p_s, goal.position, counter, cfg,
                                                     self.lo, self.hi)
            else:
                path, reached, n = informative_rrt(vol, p_s, goal.position, counter, cfg,
                                                   self.lo, self.hi, self.rng)
            expansions += n
            if tried is None:
                tried = (goal, path, reached)
            if reached:
                tried = (goal, path, reached)
                break
        goal, path, reached = tried
        goal_rank = rank if reached else 0
        T_search = time.perf_counter() - t2
        T_query = counter.seconds
        T_planner = max(0.0, T_search - T_query)

        views = self.views_on_path(vol, nerf, path, goal, reached)
        status = ("ok" if goal_rank == 0 else f"ok: goal was the {goal_rank + 1}. best view (better ones unreachable)") \
            if reached else "goal unreachable: planned to the nearest reachable node"
        timing = {"T_s": T_s, "T_train": T_train, "T_query": T_query, "T_planner": T_planner,
                  "T_SP": T_train + T_query + T_planner}
        return StepResult(status, path, views, locs, norm, best, goal, r2, timing,
                          counter.count, expansions, reached, radius)

    def views_on_path(self, vol, nerf, path: np.ndarray, goal: View, reached: bool) -> list[View]:
        cfg = self.cfg
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1) if len(path) > 1 else np.zeros(0)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        total = s[-1]
        picks = []
        k = 1
        while k * cfg.l_view < total - 0.5 * cfg.l_view:
            target = k * cfg.l_view
            i = int(np.searchsorted(s, target))
            picks.append(i)
            k += 1
        locs = [path[i] for i in picks]
        views = self.best_directions(vol, nerf, np.array(locs)) if locs else []
        end = path[-1]
        if reached and np.linalg.norm(end - goal.position) < 1e-9:
            views.append(goal)
        else:
            views += self.best_directions(vol, nerf, end[None])
        return views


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


def _clearance(vol: TsdfVolume, pts: np.ndarray) -> np.ndarray:
    """Distance (m) from each point's voxel to the nearest occupied voxel (0 outside)."""
    from scipy import ndimage

    key = ("clearance", vol.version)
    cache = getattr(vol, "_planner_clearance", None)
    if cache is None or cache[0] != key:
        occ = vol.states() == OCCUPIED
        dist = (ndimage.distance_transform_edt(~occ, sampling=vol.voxel_size) if occ.any()
                else np.full(occ.shape, np.inf))
        cache = (key, dist)
        vol._planner_clearance = cache
    idx, inside = vol.index_of(np.atleast_2d(pts))
    out = np.zeros(len(idx))
    i = idx[inside]
    out[inside] = cache[1][i[:, 0], i[:, 1], i[:, 2]]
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
            if radius == 0.0:  # ... but only towards lower inflation, never deeper in
                free[inside] &= _clearance(vol, pts[inside]) >= _clearance(vol, p[None])[0] - 1e-9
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
    reached = -1
    it = 0
    for it in range(1, cfg.rrt_iterations + 1):
        if rng.random() < cfg.rrt_goal_bias:
            target = p_g
        else:
            target = p_s + rng.uniform(-radius, radius, 3)
            target = np.clip(target, lo, hi)
        arr = np.array(nodes)
        d = np.linalg.norm(arr - target, axis=1)
        near_i = int(np.argmin(d))
        direction = target - arr[near_i]
        dist = float(np.linalg.norm(direction))
        if dist < 1e-9:
            continue
        q = arr[near_i] + direction * min(1.0, step / dist)
        if not _in_bounds(q[None], lo, hi)[0]:
            continue
        close = np.flatnonzero(np.linalg.norm(arr - q, axis=1) <= cfg.rrt_neighbour_radius)
        if near_i not in close:
            close = np.append(close, near_i)
        free = vol.segments_free(arr[close], np.repeat(q[None], len(close), 0), cfg.inflation)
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
        length.append(length[best] + float(np.linalg.norm(q - arr[best])))
        gsum.append(gsum[best] + gq)
        count.append(count[best] + 1)
        if np.linalg.norm(q - p_g) <= cfg.goal_tolerance and \
                vol.segments_free(q[None], p_g[None], cfg.inflation)[0]:
            reached = len(nodes) - 1
            break
    end = reached if reached >= 0 else int(np.argmin(np.linalg.norm(np.array(nodes) - p_g, axis=1)))
    chain = []
    while end >= 0:
        chain.append(nodes[end])
        end = parent[end]
    path = np.array(chain[::-1])
    if reached >= 0:
        path = np.vstack([path, p_g[None]])
    return path, reached >= 0, it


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


def shortcut(vol, path: np.ndarray, inflation: float) -> np.ndarray:
    """Greedy line-of-sight shortening: from each kept point, jump to the farthest
    later point reachable by one free segment."""
    if len(path) <= 2:
        return path
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not vol.segments_free(path[i][None], path[j][None],
                                                  inflation)[0]:
            j -= 1
        out.append(path[j])
        i = j
    return np.array(out)

def plan_from(vol, result: StepResult, plan_id: int, budget_left: int, inflation: float,
              info: dict | None = None):
    """The Plan the tracker flies for a step's result: its views (at most
    ``budget_left``) as capture waypoints, the path between them cut at each view and
    shortened where a straight segment at ``inflation`` from obstacles is free (``shortcut``)."""
    from gainfield.control import Waypoint
    from gainfield.plan import Plan

    views = result.views[:budget_left]
    waypoints: list[Waypoint] = []
    path = result.path
    # Cut the path at each view (nearest path point), shortcut each piece.
    cursor = 0
    for v in views:
        d = np.linalg.norm(path[cursor:] - v.position, axis=1)
        k = cursor + int(np.argmin(d))
        piece = np.vstack([path[cursor:k + 1], v.position[None]])
        piece = shortcut(vol, piece, inflation)
        for p in piece[1:-1]:
            waypoints.append(Waypoint(p, v.yaw, v.pitch, view=False))
        waypoints.append(Waypoint(np.asarray(v.position, float), v.yaw, v.pitch, view=True))
        cursor = k
    return Plan(plan_id, waypoints, result.status, dict(info or {}))
