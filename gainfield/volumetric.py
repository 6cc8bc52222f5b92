"""The volumetric baselines of the paper's Table II, AEP and IPP, as view path planners
(gainfield.planning).  No Drake, no NeRF: their gain is volumetric, computed on the mission's
coarse occupancy map (the TsdfVolume: unobserved / empty / occupied voxels and their
observation weights), and their reconstruction is the fine TSDF of the keyframes they
capture (gainfield.fine_tsdf, scored by the same protocol as the NeRF).

Both are written from their papers and from the behaviour of their public code (AEP:
mseln/aeplanner; IPP: ethz-asl/mav_active_3d_planning), on the same vehicle, camera,
occupancy map, collision checks (segments at the scene's inflation radius, unknown space
not traversable; from a start the map has grown around, inside the inflation radius, along
empty voxels towards more clearance, as the gain-field planners leave it) and view budget as
the gain-field planner.  One planning step executes
what the published planner executes (AEP: the first edge of the best branch; IPP: one
segment), and its end is one captured view.  Lengths are the published ones for a
cabin-sized scene (voxels of 0.1-0.2 m, sampling radius 3 m) scaled with the scene's
sampling radius l_s / 3 m.  Assumptions the papers leave open are marked "Assumed".

- **AEP** (Selin et al., RA-L 2019): a receding-horizon RRT of next-best-views around the
  vehicle, each node scored gain(n) exp(-lambda |edge|) plus its parent's score, with the
  gain the unknown volume in the best yaw window of a spherical sector (Sec. III-A of the
  paper; the code's cubature over 10-degree columns).  The best branch's first node is
  executed and the rest seeds the next tree.  When no node scores above ``zero_gain``
  the global planner flies to the nearest cached frontier (a past node whose gain, re-
  evaluated on the current map, is above ``frontier_gain``); none: the cached node of the
  highest gain (assumed, so that it spends the budget); no gain left: exploration done.
- **IPP** (Schmid et al., RA-L 2020): one persistent tree of trajectory segments, grown
  every step by RRT*-like expansion (the new segment takes the parent that maximises its
  value), pruned where the map has made a segment untraversable, with gains re-computed
  near the vehicle; after a segment is executed its end is the root and the old root's
  other branches are rewired into the new root's tree, or hang from the old root,
  re-inserted with no gain (the reference RRT*'s rewire_root / reinsert_root).  The gain
  of a segment's end is the reconstruction gain of the best of 12 yaws, counted inside the
  target volume (the scene's evaluation box, as the reference counts its target bounding
  volume): unobserved frontier voxels count 1, observed surface voxels the share a new
  measurement would add to their weight, w_new / (w_new + w).  The value of a node is the
  best gain-over-cost ratio of a path through it (GlobalNormalizedGain); the root's child
  of the highest value is executed.  New nodes are sampled in the flight volume (outside
  samples rejected, not clipped onto its faces).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from gainfield.camera import look_at
from gainfield.planning import PlannerSetup, PlanRequest, StepResult, View, ViewPathPlanner
from gainfield.tsdf import EMPTY, OCCUPIED, UNOBSERVED

_COLUMN = math.radians(10.0)   # azimuth and polar step of the gain's spherical sector (AEP)


def _scale(setup: PlannerSetup) -> float:
    return max(1.0, float(setup.planning.l_s) / 3.0)


def sector(vol, p, pitch: float, vfov: float, r_max: float, value, weight_volume: bool):
    """Per-azimuth-column sums (36 columns of 10 degrees, column j centred at
    -pi + (j + 0.5) 10deg) of ``value(states, idx, r)`` over samples every voxel along rays
    of a spherical sector around position ``p``: polar angles within vfov / 2 of the
    elevation ``pitch``, ranges to ``r_max``, each ray stopping at the first occupied voxel
    or the map's edge.  With ``weight_volume``, each sample counts its volume element
    (AEP's cubature, 2 r^2 dr dtheta sin(phi) sin(dphi / 2)), else 1."""
    dr = vol.voxel_size
    n_az = int(round(2 * math.pi / _COLUMN))
    az = -math.pi + (np.arange(n_az) + 0.5) * _COLUMN
    n_pol = max(1, int(round(vfov / _COLUMN)))
    elev = pitch + (np.arange(n_pol) - 0.5 * (n_pol - 1)) * _COLUMN
    phi = 0.5 * math.pi - elev                              # polar angle from +z
    d = np.stack([np.sin(phi)[:, None] * np.cos(az)[None, :],
                  np.sin(phi)[:, None] * np.sin(az)[None, :],
                  np.repeat(np.cos(phi)[:, None], n_az, 1)], -1).reshape(-1, 3)
    ts = np.arange(1, int(r_max / dr) + 1) * dr
    pts = np.asarray(p, float) + d[:, None, :] * ts[None, :, None]
    idx, inside = vol.index_of(pts.reshape(-1, 3))
    grid = vol.states()
    states = np.full(len(idx), OCCUPIED, np.uint8)          # outside the map: the ray ends
    i = idx[inside]
    states[inside] = grid[i[:, 0], i[:, 1], i[:, 2]]
    states = states.reshape(len(d), len(ts))
    idx = np.where(inside[:, None], idx, 0).reshape(len(d), len(ts), 3)
    stopped = np.cumsum(states == OCCUPIED, axis=1) > 0
    before = ~np.concatenate([np.zeros((len(d), 1), bool), stopped[:, :-1]], axis=1)  # hit included
    vals = value(states, idx, ts[None, :]) * before
    if weight_volume:
        sin_phi = np.repeat(np.sin(phi), n_az)
        vals = vals * (2.0 * ts[None, :] ** 2 * dr * _COLUMN * math.sin(0.5 * _COLUMN)) * sin_phi[:, None]
    return vals.sum(axis=1).reshape(n_pol, n_az).sum(axis=0), az


def best_window(columns: np.ndarray, az: np.ndarray, width: float) -> tuple[float, float]:
    """(sum, centre yaw) of the best circular window of ``width`` radians of columns."""
    k = max(1, int(round(width / _COLUMN)))
    padded = np.concatenate([columns, columns[:k - 1]])
    sums = np.convolve(padded, np.ones(k), mode="valid")[:len(columns)]
    j = int(np.argmax(sums))
    yaw = az[j] + 0.5 * (k - 1) * _COLUMN
    return float(sums[j]), float((yaw + math.pi) % (2 * math.pi) - math.pi)


class _VolumetricPlanner(ViewPathPlanner):
    uses_model = False

    def __init__(self, setup: PlannerSetup):
        super().__init__(setup)
        cam = setup.camera
        self.vfov = float(cam.fov_y)
        self.hfov = 2.0 * math.atan(math.tan(0.5 * cam.fov_y) * cam.width / cam.height)
        self.k = _scale(setup)
        self.r_max = float(setup.planning.d_f)
        self.inflation = float(setup.planning.inflation)
        self.lo, self.hi = np.asarray(setup.flight_lo, float), np.asarray(setup.flight_hi, float)
        self.center = np.asarray(setup.scene_center, float)
        self.rng = np.random.default_rng([setup.seed, 11])

    @classmethod
    def from_setup(cls, setup: PlannerSetup):
        return cls(setup)

    def pitch_at(self, p) -> float:
        """Assumed: the gimbal looks at the scene centre's height for object scenes (every
        method's camera does), level indoors; the gain's sector is centred on that pitch."""
        if self.setup.indoor:
            return 0.0
        return float(look_at(p, self.center)[1])


def _in(p, lo, hi) -> bool:
    return bool(np.all(p >= lo - 1e-9) and np.all(p <= hi + 1e-9))


@dataclasses.dataclass
class _Node:
    position: np.ndarray
    parent: int
    gain: float = 0.0
    yaw: float = 0.0
    score: float = 0.0
    length: float = 0.0     # path length from the root
    visited: bool = False   # IPP: a re-inserted old root, seen already, whose gain stays 0


class AepPlanner(_VolumetricPlanner):
    """AEP (see the module docstring).  Defaults are aeplanner's exploration.yaml at a
    cabin-sized scene: extension range 1 m, sampling ball 3 m (its 10 m ball is larger
    than our scenes' l_s), lambda 0.75 /m, 15 nodes (up to 30 while no node scores above
    ``zero_gain``), thresholds relative to the largest gain a view can have (its 25 m^3
    and 16 m^3 of a 60 m^3 sector: 0.4 and 0.25)."""

    name = "AEP"

    def __init__(self, setup: PlannerSetup, extension: float = 1.0, lam: float = 0.75,
                 min_nodes: int = 15, max_nodes: int = 30, zero_gain: float = 0.4,
                 frontier_gain: float = 0.25, cache_gain: float = 0.03, max_tries: int = 2000):
        super().__init__(setup)
        self.extension = extension * self.k
        self.radius = float(setup.planning.l_s)
        self.lam = lam / self.k
        self.min_nodes, self.max_nodes, self.max_tries = min_nodes, max_nodes, max_tries
        # The largest gain a view can have: the sector's volume, r^3 / 3 x hfov x 2 sin(vfov / 2).
        full = self.r_max ** 3 / 3.0 * self.hfov * 2.0 * math.sin(0.5 * self.vfov)
        self.zero_gain = zero_gain * full
        self.frontier_gain = frontier_gain * full
        self.cache_gain = cache_gain * full
        self.branch: list[np.ndarray] = []     # the rest of the last best branch
        self.cache: list[np.ndarray] = []      # every node whose gain was computed

    def gain(self, vol, p) -> tuple[float, float]:
        """(unknown volume m^3 in the best yaw window, that yaw) at position p."""
        cols, az = sector(vol, p, self.pitch_at(p), self.vfov, self.r_max,
                          lambda st, idx, r: (st == UNOBSERVED).astype(float), weight_volume=True)
        return best_window(cols, az, self.hfov)

    def plan(self, request: PlanRequest) -> StepResult:
        vol, p0 = request.occupancy, np.asarray(request.position, float)
        t0 = time.perf_counter()
        g0, y0 = self.gain(vol, p0)
        nodes = [_Node(p0, -1, g0, y0, g0, 0.0)]
        self.cache.append(p0)
        # The previous best branch (without the executed node) seeds the tree, re-scored.
        for q in self.branch:
            parent = len(nodes) - 1
            if not self.free_segment(vol, nodes[parent].position, q):
                break
            self._add(vol, nodes, q, parent)
        tries = 0
        while tries < self.max_tries and (len(nodes) < self.min_nodes or (
                len(nodes) < self.max_nodes and max(n.score for n in nodes[1:] or [nodes[0]]) <= self.zero_gain)):
            tries += 1
            u = self.rng.normal(size=3)
            s = p0 + u / np.linalg.norm(u) * self.radius * self.rng.random() ** (1 / 3)
            arr = np.array([n.position for n in nodes])
            d = np.linalg.norm(arr - s, axis=1)
            near = np.flatnonzero(d <= self.extension + 0.5 * self.k)
            parent = int(near[np.argmin([nodes[i].length for i in near])]) if len(near) else int(np.argmin(d))
            step = s - arr[parent]
            n = float(np.linalg.norm(step))
            if n < 1e-9:
                continue
            q = arr[parent] + step * min(1.0, self.extension / n)
            if vol.state_at(q[None])[0] != EMPTY or not self.free_segment(vol, arr[parent], q):
                continue
            self._add(vol, nodes, q, parent)
        T_local = time.perf_counter() - t0
        best = max(range(1, len(nodes)), key=lambda i: nodes[i].score, default=None)
        if best is not None and nodes[best].score > self.zero_gain:
            return self._local(nodes, best, p0, T_local, "ok: local")
        # Global: the nearest reachable frontier among the cached nodes.
        self.branch = []
        t1 = time.perf_counter()
        result = self._global(vol, p0, nodes)
        if not result.views and best is not None and nodes[best].gain > 0:
            # Assumed (as in _global): rather than end with gain left near the vehicle.
            result = self._local(nodes, best, p0, T_local, "ok: local, below the zero-gain threshold")
        result.timing.update({"T_local": T_local, "T_global": time.perf_counter() - t1})
        return result

    def _local(self, nodes, best, p0, T_local, status) -> StepResult:
        """The first node of the branch to ``best`` (executed), the rest kept for the next tree."""
        chain = []
        i = best
        while i > 0:
            chain.append(i)
            i = nodes[i].parent
        chain = chain[::-1]
        first = nodes[chain[0]]
        self.branch = [nodes[i].position for i in chain[1:]]
        view = View(first.position, first.yaw, self.pitch_at(first.position), first.gain)
        return StepResult(status, np.array([p0, first.position]), [view], goal=view,
                          reached_goal=True, expansions=len(nodes), timing={"T_local": T_local},
                          extra={"best_score": nodes[best].score, "nodes": len(nodes)})

    def _add(self, vol, nodes, q, parent) -> None:
        g, y = self.gain(vol, q)
        self.cache.append(q)
        e = float(np.linalg.norm(q - nodes[parent].position))
        nodes.append(_Node(q, parent, g, y, nodes[parent].score + g * math.exp(-self.lam * e),
                           nodes[parent].length + e))

    def _global(self, vol, p0, nodes) -> StepResult:
        from gainfield.planner import PlannerConfig, informative_astar

        scored = []
        for q in self.cache:
            if np.linalg.norm(q - p0) < 0.5 * self.extension:
                continue
            g, y = self.gain(vol, q)
            if g > self.cache_gain and vol.free_at(q[None], self.inflation)[0]:
                scored.append((float(np.linalg.norm(q - p0)), q, g, y))
        frontiers = [f for f in scored if f[2] > self.frontier_gain]
        fallback = not frontiers and bool(scored)
        if fallback:
            # Assumed: where aeplanner would end its exploration (no frontier above its
            # threshold), it goes on to the cached node of the highest gain (above the
            # cache's own threshold), so that it spends the view budget as every method does.
            frontiers = [max(scored, key=lambda f: f[2])]
        # Deduplicate (cache points within one extension of a nearer one add nothing); the
        # cache keeps what still has gain above its threshold.
        def spread(items):
            out = []
            for f in sorted(items, key=lambda f: f[0]):
                if all(np.linalg.norm(f[1] - k[1]) > self.extension for k in out):
                    out.append(f)
            return out

        self.cache = [f[1] for f in spread(scored)]
        kept = spread(frontiers)
        if not kept:
            return StepResult("no frontiers left: exploration done", np.array([p0]), [],
                              extra={"nodes": len(nodes)})
        cfg = PlannerConfig(ip_cost=False, l_step=self.setup.planning.l_step, inflation=self.inflation,
                            goal_tolerance=self.setup.planning.goal_tolerance, lambda_rank=1.0)
        best = None
        for _, q, g, y in kept[:5]:   # the shortest path among the nearest five
            path, reached, _ = informative_astar(vol, p0, q, None, cfg, self.lo, self.hi)
            if reached:
                L = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
                if best is None or L < best[0]:
                    best = (L, path, q, g, y)
        if best is None:
            return StepResult("goal unreachable: no cached frontier reachable", np.array([p0]), [],
                              extra={"frontiers": len(kept)})
        _, path, q, g, y = best
        view = View(q, y, self.pitch_at(q), g)
        return StepResult("ok: global, best cached node (no frontier above the threshold)" if fallback
                          else "ok: global frontier", path, [view], goal=view, reached_goal=True,
                          extra={"frontiers": len(kept), "nodes": len(nodes)})


class IppPlanner(_VolumetricPlanner):
    """IPP (see the module docstring).  Defaults are mav_active_3d_planning's
    reconstruction_planner.yaml at a cabin-sized scene: segments of at most 1.5 m, cropped
    0.3 m before an obstacle, at least 0.5 m long and 1.0 m from other nodes; parents
    within 1.6 m; gains re-computed within 3 m of the vehicle.  Assumed: ``expansions``
    expansions a step (its tree grows continuously while the vehicle flies), a new
    measurement's weight (d_u / z)^2 (one frontal observation at the middle of the
    working range weighs as one of the map's observations), cost = segment length."""

    name = "IPP"

    def __init__(self, setup: PlannerSetup, segment: float = 1.5, crop: float = 0.3,
                 min_segment: float = 0.5, min_spacing: float = 1.0, parent_radius: float = 1.6,
                 update_radius: float = 3.0, expansions: int = 30, max_tries: int = 400):
        super().__init__(setup)
        k = self.k
        self.segment, self.crop, self.min_segment = segment * k, crop * k, min_segment * k
        self.min_spacing, self.parent_radius, self.update_radius = min_spacing * k, parent_radius * k, update_radius * k
        self.expansions, self.max_tries = expansions, max_tries
        self.d_u = 0.5 * (setup.planning.d_min + setup.planning.d_max)
        # The reference's evaluator counts voxels in a target bounding volume only (its
        # /target_bounding_volume): here the scene's evaluation box, the region to be
        # reconstructed (without a scene: the flight volume).
        if setup.scene is not None:
            self.target_lo, self.target_hi = setup.scene.evaluation_bounds()
        else:
            self.target_lo, self.target_hi = self.lo, self.hi
        self.nodes: list[_Node] = []
        self._frontier = (None, None, None)   # (map, version), frontier voxels, target voxels

    # -- gain -------------------------------------------------------------------------------
    def frontier(self, vol) -> tuple[np.ndarray, np.ndarray]:
        """Unobserved voxels next to an occupied one (26-neighbours): where surface continues
        into the unknown (the code: the first known neighbour is occupied); and the voxels of
        the target volume.  Both cached per map version."""
        from scipy import ndimage

        key = self._frontier[0]
        if key is None or key[0] is not vol or key[1] != vol.version:
            st = vol.states()
            near_occ = ndimage.binary_dilation(st == OCCUPIED, structure=np.ones((3, 3, 3), bool))
            self._frontier = ((vol, vol.version), near_occ & (st == UNOBSERVED), self.in_target(vol))
        return self._frontier[1], self._frontier[2]

    def in_target(self, vol) -> np.ndarray:
        """Voxels whose centre lies in the target volume (a grid of the map's shape)."""
        axes = [vol.origin[k] + vol.voxel_size * np.arange(vol.dims[k]) for k in range(3)]
        inside = [(a >= self.target_lo[k]) & (a <= self.target_hi[k]) for k, a in enumerate(axes)]
        return inside[0][:, None, None] & inside[1][None, :, None] & inside[2][None, None, :]

    def gain(self, vol, p) -> tuple[float, float]:
        front, target = self.frontier(vol)
        weight = vol.weight

        def value(st, idx, r):
            i, j, k = idx[..., 0], idx[..., 1], idx[..., 2]
            f = front[i, j, k] & (st == UNOBSERVED)
            w = weight[i, j, k]
            w_new = (self.d_u / np.maximum(r, 1e-3)) ** 2
            impact = np.where(st == OCCUPIED, w_new / (w_new + w), 0.0)
            impact = np.where(impact > 0.01, impact, 0.0)
            return (f.astype(float) + impact) * target[i, j, k]

        cols, az = sector(vol, p, self.pitch_at(p), self.vfov, self.r_max, value, weight_volume=False)
        return best_window(cols, az, self.hfov)

    # -- tree -------------------------------------------------------------------------------
    def _values(self) -> np.ndarray:
        """GlobalNormalizedGain: per node, the best sum(gain)/sum(cost) over the root-to-n
        paths through it (n in its subtree)."""
        n = len(self.nodes)
        G, C = np.zeros(n), np.zeros(n)
        for i in range(1, n):   # parents precede children
            p = self.nodes[i].parent
            G[i] = G[p] + self.nodes[i].gain
            C[i] = C[p] + self.nodes[i].length
        ratio = np.where(C > 0, G / np.maximum(C, 1e-9), 0.0)
        best = ratio.copy()
        for i in range(n - 1, 0, -1):
            p = self.nodes[i].parent
            best[p] = max(best[p], best[i])
        return best

    def _prune(self, vol, p0) -> None:
        """The tree as the vehicle finds it at p0: the root there, segments the map has made
        untraversable pruned with their subtrees, gains within ``update_radius`` of the
        vehicle re-computed (the map has changed there most)."""
        if not self.nodes:
            self.nodes = [_Node(p0, -1)]
            return
        self.nodes[0].position = p0
        keep = {0: 0}
        nodes = [_Node(p0, -1)]
        for i, n in enumerate(self.nodes[1:], start=1):   # parents precede children
            if n.parent not in keep:
                continue
            a = nodes[keep[n.parent]].position
            if not self.free_segment(vol, a, n.position):
                continue
            keep[i] = len(nodes)
            nodes.append(_Node(n.position, keep[n.parent], n.gain, n.yaw, 0.0,
                               float(np.linalg.norm(n.position - a)), n.visited))
        self.nodes = nodes
        for n in self.nodes[1:]:
            if not n.visited and np.linalg.norm(n.position - p0) <= self.update_radius:
                n.gain, n.yaw = self.gain(vol, n.position)

    def _reroot_at(self, vol, new_root: int) -> None:
        """The tree after executing the segment to ``new_root``, as the reference's RRT*
        rewires its root: that node becomes the root; each other branch of the old root is
        moved, with its subtree, to the best parent (by the value of the path through it)
        among the new root's tree within ``parent_radius`` over a free segment; the
        branches that find none hang from the old root, re-inserted as a child of the new
        root with no gain of its own (it has been seen: ``visited``), so they stay
        reachable but nothing sends the vehicle back for the old root itself.  Parents
        precede children."""
        n = len(self.nodes)
        parent = [x.parent for x in self.nodes]
        parent[new_root] = -1
        kids = [[] for _ in range(n)]
        for i in range(1, n):
            if i != new_root:
                kids[parent[i]].append(i)

        def subtree(r):
            out, k = [r], 0
            while k < len(out):
                out += kids[out[k]]
                k += 1
            return out

        tree = subtree(new_root)
        sums = {new_root: (0.0, 0.0)}
        for i in tree[1:]:
            g, c = sums[parent[i]]
            sums[i] = (g + self.nodes[i].gain, c + float(np.linalg.norm(
                self.nodes[i].position - self.nodes[parent[i]].position)))
        to_rewire = list(kids[0])
        kids[0] = []
        moved = True
        while moved:
            moved = False
            for c in list(to_rewire):
                q = self.nodes[c].position
                best, best_v = -1, -math.inf
                for a in tree:
                    e = float(np.linalg.norm(q - self.nodes[a].position))
                    if e > self.parent_radius or not self.free_segment(vol, self.nodes[a].position, q):
                        continue
                    v = (sums[a][0] + self.nodes[c].gain) / (sums[a][1] + e)
                    if v > best_v:
                        best, best_v = a, v
                if best < 0:
                    continue
                parent[c] = best
                kids[best].append(c)
                to_rewire.remove(c)
                for i in subtree(c):
                    g, cc = sums[parent[i]]
                    sums[i] = (g + self.nodes[i].gain, cc + float(np.linalg.norm(
                        self.nodes[i].position - self.nodes[parent[i]].position)))
                    tree.append(i)
                moved = True
        if to_rewire:
            old = self.nodes[0]
            old.gain, old.visited = 0.0, True
            parent[0] = new_root
            kids[new_root].append(0)
            kids[0] = to_rewire
        order = subtree(new_root)
        index = {o: k for k, o in enumerate(order)}
        nodes = []
        for o in order:
            x = self.nodes[o]
            pa = parent[o] if o != new_root else -1
            length = 0.0 if pa < 0 else float(np.linalg.norm(x.position - self.nodes[pa].position))
            nodes.append(_Node(x.position, -1 if pa < 0 else index[pa], x.gain, x.yaw, 0.0, length,
                               x.visited))
        self.nodes = nodes

    def _expand(self, vol, p0) -> None:
        arr = np.array([n.position for n in self.nodes])
        near_root = int(np.sum(np.linalg.norm(arr - p0, axis=1) <= self.segment))
        if near_root < 10:
            u = self.rng.normal(size=3)
            s = p0 + u / np.linalg.norm(u) * self.segment
            if not _in(s, self.lo, self.hi):
                return            # rejected, not clipped: clipping piles nodes on the bounds
        else:
            s = self.rng.uniform(self.lo, self.hi)
        from gainfield.planner import steer

        j, q = steer(arr, s, self.segment)
        if q is None:
            return
        # Crop at the first untraversable point, less the crop margin.
        L = float(np.linalg.norm(q - arr[j]))
        ts = np.linspace(0.0, 1.0, max(2, int(L / (0.5 * vol.voxel_size)) + 1))
        pts = arr[j] + (q - arr[j]) * ts[:, None]
        ok = vol.free_at(pts, self.inflation) & np.all((pts >= self.lo) & (pts <= self.hi), axis=1)
        if not ok[0]:
            # The parent is inside inflated space: no cropping, the whole segment must leave
            # it by the escape rule (free_segment).
            if not self.free_segment(vol, arr[j], q):
                return
            ok[:] = True
        if not ok.all():
            bad = int(np.argmin(ok))
            L = max(0.0, ts[bad] * L - self.crop)
            q = arr[j] + (q - arr[j]) * (L / max(float(np.linalg.norm(q - arr[j])), 1e-9))
        if L <= self.min_segment or np.min(np.linalg.norm(arr - q, axis=1)) < self.min_spacing:
            return
        g, y = self.gain(vol, q)
        # The parent (among nodes within parent_radius with a free segment) of the best value.
        cand = np.flatnonzero(np.linalg.norm(arr - q, axis=1) <= self.parent_radius)
        if j not in cand:
            cand = np.append(cand, j)
        best, best_v = -1, -math.inf
        G = self._path_sums()
        for c in cand:
            if not self.free_segment(vol, arr[c], q):
                continue
            e = float(np.linalg.norm(q - arr[c]))
            v = (G[c][0] + g) / (G[c][1] + e)
            if v > best_v:
                best, best_v = int(c), v
        if best < 0:
            return
        self.nodes.append(_Node(q, best, g, y, 0.0, float(np.linalg.norm(q - arr[best]))))

    def _path_sums(self):
        out = [(0.0, 0.0)]
        for n in self.nodes[1:]:
            g, c = out[n.parent]
            out.append((g + n.gain, c + n.length))
        return out

    def plan(self, request: PlanRequest) -> StepResult:
        vol, p0 = request.occupancy, np.asarray(request.position, float)
        t0 = time.perf_counter()
        self._prune(vol, p0)
        added, tries = 0, 0
        while added < self.expansions and tries < self.max_tries:
            tries += 1
            before = len(self.nodes)
            self._expand(vol, p0)
            added += len(self.nodes) - before
        values = self._values()
        children = [i for i, n in enumerate(self.nodes) if n.parent == 0]
        timing = {"T_tree": time.perf_counter() - t0}
        if not children:
            return StepResult("goal unreachable: the tree has no segment from here", np.array([p0]), [],
                              timing=timing, extra={"nodes": len(self.nodes)})
        best = max(children, key=lambda i: (values[i], -i))
        node = self.nodes[best]
        view = View(node.position, node.yaw, self.pitch_at(node.position), node.gain)
        # Executed: the root moves to that segment's end; the rest of the tree stays.
        self._reroot_at(vol, best)
        return StepResult("ok", np.array([p0, node.position]), [view], goal=view, reached_goal=True,
                          expansions=tries, timing=timing,
                          extra={"nodes": len(self.nodes), "value": float(values[best])})
