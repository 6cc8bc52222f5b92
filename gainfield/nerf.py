"""Uncertainty-aware NeRF that learns online, fast enough for a 2-core CPU (torch, no Drake).

Field F(x, d) -> (mu: RGB colour, sigma^2: colour variance, rho: density), as in NeurAR.
The reference 8 x 256 MLP costs ~2 s per 1024-ray step on this CPU; here the field is a
two-level tri-plane (planes xy, xz, yz at 128^2 and 512^2, 8 channels each, features summed
over planes) read with bilinear ``grid_sample`` and decoded by a tiny MLP (one 64-wide
hidden layer for density, one more with the view direction for colour and variance).

Sampling uses depth, through one shared sampler (:func:`sample_depths`): per ray, stratified
samples in [near, far] for free space plus samples in a band around a depth guess, the
sensed depth in training and the coarse TSDF's ray-cast depth at query time.  Rays with no
return (sky, far background) have no guess: all their samples are stratified, and the
known background colour is composited behind them.  Training jitters the strata (8 over
[near, far], 16 in the band), so it fits the integral along each ray in expectation; query
renders (evaluation, meshes) take the midpoints of more strata (``query_coarse``,
``query_surface``: 32 and 24), a closer reading of that integral than 8 fixed midpoints a
metre apart, and on the CPU run as one compiled pass a ray (:mod:`gainfield.query_render`).

Unknown space is fog: the density starts at ``init_density`` per metre and the variance at
``init_variance`` everywhere, and training clears the fog where rays saw free space and
lowers the variance where colours were fitted.  A view of space nobody saw therefore keeps
a high neural uncertainty; without the fog its render weights would be ~0 and the
paper's uncertainty sum_i W_ri sigma_ri^2 would call it certain.

Losses per ray r (weights are parameters of :class:`NerfConfig`):

- colour: Gaussian negative log-likelihood with the composited variance,
  0.5 log(s_r) + 0.5 |C_r - C^_r|^2 / (3 s_r), s_r = sum_i W_ri sigma_ri^2 + T_r s_bg + eps,
  averaged over the rays of the batch (a per-ray variance; the reference code uses one
  variance for the whole batch, the batch mean of s_r, which cannot tell rays apart);
  for the first ``mse_warmup`` iterations plain MSE, so the variance does not absorb
  the large early errors;
- depth: |D^_r - D_r| / far on rays with a return;
- free space: sum of the render weights in front of the sensed surface (more than
  ``surface_band`` before it) and, on rays with no return, the total opacity;
- total variation of the planes: for each, the mean squared difference of neighbouring
  texels along both axes (``w_tv``; its gradient is added after the backward pass,
  :func:`add_tv_gradient`).  Adam scales each texel's step by its own gradients' running
  size, so texels that no ray has read move towards their neighbours at nearly the full
  rate, whatever the weight, while those the data keeps reading move little: the term
  fills the unseen parts of the planes smoothly instead of leaving their initial noise
  (the weight, chosen on validation views, sets how much it smooths the seen parts).

Deterministic on the CPU for a given seed (one torch generator and one numpy generator).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from gainfield.camera import CameraModel
from gainfield.keyframe import Keyframe


@dataclasses.dataclass
class NerfConfig:
    resolutions: tuple = (128, 512)
    channels: int = 8
    hidden: int = 64
    n_coarse: int = 8            # stratified samples in [near, far]
    n_surface: int = 16          # samples in the band around the depth guess
    surface_band: float = 0.2    # half-width of that band, metres
    near: float = 0.1
    far: float = 8.0
    rays_per_step: int = 1024
    lr_planes: float = 2e-2
    lr_mlp: float = 2e-3
    w_depth: float = 5.0         # chosen on validation views (diagrams/scenario.py's w_depth)
    w_free: float = 0.1
    w_tv: float = 0.1            # total variation of the planes (diagrams/scenario.py's w_tv)
    mse_warmup: int = 300
    init_density: float = 0.5    # per metre, "fog" where nothing was seen
    init_variance: float = 0.3
    min_variance: float = 1e-3
    recent_keyframes: int = 3    # half of every batch comes from the newest ones (0: none)
    uncertainty_rays: int = 1000
    weighted_uncertainty: bool = True  # False: the reference code's unweighted sum
    # Planning's view uncertainty skips the colour branch at samples of smaller weight
    # (0: every sample inside the box; see render_variance).
    uncertainty_min_weight: float = 1e-4
    # Query renders (no gradient) run the colour branch only at samples of larger weight
    # (0: at every sample); the skipped ones change a pixel by at most S x this.
    render_min_weight: float = 1e-4
    # Query renders (Nerf.render, render_pixels: evaluation, meshes) sample each ray at the
    # midpoints of this many strata over [near, far] and in the surface band (0: n_coarse,
    # n_surface, the training's).  Training jitters its 8 + 16 strata, so it fits the
    # integral along the ray in expectation; 8 fixed midpoints 1 m apart (7 m on alexander)
    # read it coarsely.  Chosen on validation views of stored missions (README).
    query_coarse: int = 32
    query_surface: int = 24
    # Query renders on the CPU skip a sample whose cell of the density grid (occupancy_voxel)
    # has all eight nodes below this density (per metre; 0: none skipped): empty space, read
    # from the grid the depth search builds anyway (a thin surface between nodes can be
    # missed: 6-24 of a view's 160k pixels changed by more than 2 levels at 1e-3, 30-96 at
    # 0.01).  On validation views of stored missions, 0.01 gave cabin / childroom / alexander
    # +0.005 / +0.003 / -0.006 dB, a view 22 / 16 / 27% faster; 1e-3 is as fast (cabin).
    # The fog of unseen space (init_density 0.5) is never skipped.
    render_skip_density: float = 1e-3
    occupancy_voxel: float = 0.0  # >0: render-time depth search on a density grid of this spacing
    occupancy_samples: int = 192  # grid reads a ray in that search
    # The planes' share of each axis given to the focus box (the evaluation box grown by its
    # margin: config_for_scene), the rest to the field's box around it (0: uniform planes).
    # A per-axis piecewise-linear warp of the plane coordinates, a scene contraction that
    # keeps the tri-plane's axes (mip-NeRF 360 contracts radially); an axis whose focus part
    # already has that share stays uniform.  Off: 0.7 on the cabin's ring benchmark (x and y
    # texels 1.76x finer on the cabin) gave +0.00 +- 0.24 dB and C.R. 0.345 vs 0.352 on 24
    # validation views at 4400 iterations (+0.33 dB at 1900: finer planes overfit sooner);
    # with w_tv 0.1, +0.02 +- 0.31 dB against w_tv alone.
    focus_share: float = 0.0
    focus_lo: tuple = ()
    focus_hi: tuple = ()
    background: tuple = (0.8, 0.9, 1.0)
    seed: int = 0
    device: str = "auto"

    def torch_device(self) -> torch.device:
        if self.device == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        return torch.device(self.device)


def config_overrides(items) -> dict:
    """``FIELD=VALUE`` strings (a benchmark's ``--set``) as :class:`NerfConfig` overrides,
    each value typed as its field's default (tuples comma-separated)."""
    overrides = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in NerfConfig.__dataclass_fields__:
            raise ValueError(f"'{item}': expected FIELD=VALUE with FIELD one of NerfConfig's fields")
        default = getattr(NerfConfig(), key)
        overrides[key] = (tuple((type(default[0]) if default else float)(x) for x in value.split(","))
                          if isinstance(default, tuple) else type(default)(value))
    return overrides


def _softplus_inv(y: float) -> float:
    return math.log(math.expm1(y))


class TriPlaneField(nn.Module):
    """F(x, d) -> (rgb, variance, density) over the box [lo, hi] (world frame, metres)."""

    def __init__(self, lo, hi, cfg: NerfConfig, generator: torch.Generator):
        super().__init__()
        self.register_buffer("lo", torch.tensor(np.asarray(lo, np.float32)))
        self.register_buffer("hi", torch.tensor(np.asarray(hi, np.float32)))
        self.planes = nn.ParameterList()
        for res in cfg.resolutions:
            for _ in range(3):
                # Stored (1, H, W, C): a texel's C features side by side, one cache line a
                # tap for the compiled reads and their gradient (gainfield.plane_sample);
                # torch's grid_sample reads the (1, C, H, W) view of the same memory.
                self.planes.append(nn.Parameter(
                    (0.1 * torch.randn(1, cfg.channels, res, res, generator=generator))
                    .permute(0, 2, 3, 1).contiguous()))
        feat = cfg.channels * len(cfg.resolutions)
        self.trunk = nn.Linear(feat, cfg.hidden)
        self.density_head = nn.Linear(cfg.hidden, 1)
        self.color_hidden = nn.Linear(cfg.hidden + 3, cfg.hidden)
        self.color_head = nn.Linear(cfg.hidden, 4)
        for layer in (self.trunk, self.density_head, self.color_hidden, self.color_head):
            bound = 1.0 / math.sqrt(layer.in_features)
            with torch.no_grad():
                layer.weight.uniform_(-bound, bound, generator=generator)
                layer.bias.zero_()
        with torch.no_grad():
            self.density_head.bias.fill_(_softplus_inv(cfg.init_density))
            self.color_head.bias[3] = _softplus_inv(cfg.init_variance)
        self.min_variance = cfg.min_variance
        self.warped = False
        if cfg.focus_share > 0 and len(cfg.focus_lo) == 3 and len(cfg.focus_hi) == 3:
            self._init_focus(cfg)

    def _init_focus(self, cfg: NerfConfig):
        lo, hi = self.lo.double(), self.hi.double()
        a = (2.0 * (torch.tensor(cfg.focus_lo, dtype=torch.float64) - lo) / (hi - lo) - 1.0).clamp(-1, 1)
        b = (2.0 * (torch.tensor(cfg.focus_hi, dtype=torch.float64) - lo) / (hi - lo) - 1.0).clamp(-1, 1)
        if not bool((b > a).all()):
            raise ValueError(f"NerfConfig focus box {cfg.focus_lo} - {cfg.focus_hi} must be non-empty "
                             f"and overlap the field's box {lo.tolist()} - {hi.tolist()}")
        share = torch.maximum(torch.full_like(a, float(cfg.focus_share)), (b - a) / 2.0).clamp(max=1.0)
        if bool((share <= (b - a) / 2.0).all()):
            return                                    # every axis uniform: no warp at all
        outer = (a + 1.0) + (1.0 - b)                 # > 0 wherever share < 1
        ta = torch.where(outer > 0, -1.0 + 2.0 * (1.0 - share) * (a + 1.0) / outer.clamp(min=1e-12), a)
        tb = ta + 2.0 * share
        s0 = torch.where(a > -1.0, (ta + 1.0) / (a + 1.0).clamp(min=1e-12), torch.ones_like(a))
        s2 = torch.where(b < 1.0, (1.0 - tb) / (1.0 - b).clamp(min=1e-12), torch.ones_like(b))
        s1 = (tb - ta) / (b - a)
        for name, t in dict(focus_a=a, focus_b=b, focus_ta=ta, focus_tb=tb,
                            focus_s0=s0, focus_s1=s1, focus_s2=s2).items():
            self.register_buffer(name, t.float())
        self.warped = True

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        return 2.0 * (x - self.lo) / (self.hi - self.lo) - 1.0

    def plane_coords(self, xn: torch.Tensor) -> torch.Tensor:
        """The planes' coordinates of normalised points: themselves, or with a focus box
        the warp that gives it ``focus_share`` of each axis (continuous and monotone,
        [-1, 1] onto itself, linear in each of the three pieces)."""
        if not self.warped:
            return xn
        mid = self.focus_ta + (xn - self.focus_a) * self.focus_s1
        below = (xn + 1.0) * self.focus_s0 - 1.0
        above = self.focus_tb + (xn - self.focus_b) * self.focus_s2
        return torch.where(xn < self.focus_a, below, torch.where(xn > self.focus_b, above, mid))

    def features(self, xn: torch.Tensor, compiled: bool | None = None) -> torch.Tensor:
        """The features (N, levels x C) of normalised points: each level's three planes read
        bilinearly at the points' (x, y), (x, z), (y, z) and summed.  On the CPU (``compiled``
        None or True) by the compiled loops of :mod:`gainfield.plane_sample`, whose backward
        is ~6x torch's; elsewhere, or with ``compiled=False``, by ``grid_sample``."""
        xn = self.plane_coords(xn)
        if compiled is not False and _compiled_planes(self.planes, xn):
            return _PlaneFeatures.apply(xn, *self.planes)
        if not torch.is_grad_enabled() and len(xn) >= 65536:
            # Queries: one grid_sample per level over its three planes stacked (the same
            # sums, a third less time; the stacking copy pays off only on big batches).
            grid = torch.stack([xn[:, [0, 1]], xn[:, [0, 2]], xn[:, [1, 2]]]).view(3, 1, -1, 2)
            return torch.cat([F.grid_sample(torch.cat([nchw(p) for p in self.planes[3 * level:3 * level + 3]]),
                                            grid,
                                            mode="bilinear", padding_mode="border",
                                            align_corners=False).sum(dim=0)[:, 0]
                              for level in range(len(self.planes) // 3)]).T
        coords = (xn[:, [0, 1]], xn[:, [0, 2]], xn[:, [1, 2]])
        out = []
        for level in range(len(self.planes) // 3):
            acc = 0.0
            for k in range(3):
                grid = coords[k].view(1, 1, -1, 2)
                acc = acc + F.grid_sample(nchw(self.planes[3 * level + k]), grid, mode="bilinear",
                                          padding_mode="border", align_corners=False)[0, :, 0].T
            out.append(acc)
        return torch.cat(out, dim=1)

    def forward(self, x: torch.Tensor, d: torch.Tensor):
        """x (N, 3) points, d (N, 3) unit directions -> rgb (N, 3), var (N,), rho (N,)."""
        xn = self.normalise(x)
        h = F.relu(self.trunk(self.features(xn)))
        rho = F.softplus(self.density_head(h)[:, 0])
        inside = (xn.abs() <= 1.0).all(dim=1)
        rho = torch.where(inside, rho, torch.zeros_like(rho))
        c = F.relu(self.color_hidden(torch.cat([h, d], dim=1)))
        out = self.color_head(c)
        rgb = torch.sigmoid(out[:, :3])
        var = F.softplus(out[:, 3]) + self.min_variance
        return rgb, var, rho

    def density(self, x: torch.Tensor) -> torch.Tensor:
        if self._compiled_query(x):
            return self.density_and_features(x)[0]
        return self.density_and_hidden(x)[0]

    def _compiled_query(self, x: torch.Tensor) -> bool:
        """Whether a query (no gradient) can take the compiled density of
        :meth:`density_and_features` (CPU float32 planes and layers)."""
        return (not torch.is_grad_enabled() and x.device.type == "cpu" and x.dtype == torch.float32
                and self.trunk.weight.dtype == torch.float32 and self.trunk.weight.device.type == "cpu"
                and _compiled_planes(self.planes, x))

    def density_and_features(self, x: torch.Tensor):
        """Queries on the CPU: the density (N,) of points, the plane features (M, F) of the M
        points inside the box and that mask (N,), the density by one compiled pass from
        the features (:func:`gainfield.plane_sample.trunk_density`: the trunk's activations
        are never stored, ~4x torch's layers); :meth:`hidden` gives the trunk's features of
        the rows a caller keeps."""
        from gainfield import plane_sample

        xn = self.normalise(x)
        inside = (xn.abs() <= 1.0).all(dim=1)
        feats = self.features(xn[inside])
        rho_in = np.empty(len(feats), np.float32)
        plane_sample.trunk_density(
            feats.numpy(), np.ascontiguousarray(self.trunk.weight.detach().numpy().T),
            self.trunk.bias.detach().numpy(), self.density_head.weight.detach().numpy()[0],
            np.float32(self.density_head.bias.detach()[0]), rho_in)
        rho = torch.zeros(len(x), dtype=x.dtype, device=x.device)
        rho[inside] = torch.from_numpy(rho_in)
        return rho, feats, inside

    def color_from_features(self, features: torch.Tensor, d: torch.Tensor):
        """Queries on the CPU: :meth:`color_and_variance` of points with plane features
        (M, F) seen along d, the trunk and the colour branch by one compiled pass
        (:func:`gainfield.plane_sample.trunk_color`)."""
        from gainfield import plane_sample

        def t(layer):
            return np.ascontiguousarray(layer.weight.detach().numpy().T), layer.bias.detach().numpy()

        rgb = np.empty((len(features), 3), np.float32)
        var = np.empty(len(features), np.float32)
        plane_sample.trunk_color(np.ascontiguousarray(features.numpy()), np.ascontiguousarray(d.numpy()),
                                 *t(self.trunk), *t(self.color_hidden), *t(self.color_head),
                                 np.float32(self.min_variance), rgb, var)
        return torch.from_numpy(rgb), torch.from_numpy(var)

    def fused_query(self, x: torch.Tensor) -> bool:
        """Whether :meth:`render_query` can render rays of dtype/device ``x`` (the compiled
        query conditions, unwarped planes)."""
        return self._compiled_query(x) and not self.warped

    def render_query(self, o: torch.Tensor, d: torch.Tensor, guess: torch.Tensor, cfg: NerfConfig,
                     background: torch.Tensor, color: bool = True, grid: torch.Tensor | None = None,
                     median: bool = False):
        """Queries on the CPU: rgb (R, 3), depth (R,), variance (R,) and opacity (R,) of rays
        o + z d (R, 3) sampled as ``sample_depths(guess, cfg, None)``, one compiled pass a
        ray (:func:`gainfield.query_render.render`): what ``render_rays(...,
        min_weight=cfg.render_min_weight)`` gives, within ``render_min_weight`` of the opacity
        (a ray stops once its transmittance is below it).  With ``grid`` (Nz, Ny, Nx), the
        field's density at nodes spanning its box, a sample in a cell whose eight nodes are
        all below ``cfg.render_skip_density`` is skipped as empty.  ``median``: the depth is
        :func:`median_depth`'s (inf where the opacity never reaches one half)."""
        from gainfield import query_render

        def t(layer):
            return np.ascontiguousarray(layer.weight.detach().numpy().T), layer.bias.detach().numpy()

        def f32(v):
            return np.ascontiguousarray(v.detach().cpu().numpy(), np.float32)

        R = len(o)
        rgb = np.empty((R, 3), np.float32)
        depth, variance, opacity = (np.empty(R, np.float32) for _ in range(3))
        query_render.render(
            tuple(_hwc(p) for p in self.planes), int(self.planes[0].shape[3]), f32(self.lo), f32(self.hi),
            f32(o), f32(d), f32(guess), np.float32(cfg.near), np.float32(cfg.far), int(cfg.n_coarse),
            int(cfg.n_surface), np.float32(cfg.surface_band), *t(self.trunk),
            self.density_head.weight.detach().numpy()[0], np.float32(self.density_head.bias.detach()[0]),
            *t(self.color_hidden), *t(self.color_head), np.float32(self.min_variance),
            np.float32(cfg.render_min_weight), f32(background), bool(color), rgb, depth, variance, opacity,
            np.zeros((2, 2, 2), np.float32) if grid is None else f32(grid),
            np.float32(0.0 if grid is None else cfg.render_skip_density), bool(median))
        return (torch.from_numpy(rgb), torch.from_numpy(depth), torch.from_numpy(variance),
                torch.from_numpy(opacity))

    def hidden(self, features: torch.Tensor) -> torch.Tensor:
        """The trunk's features (M, hidden) of plane features (M, F)."""
        return F.relu(self.trunk(features), inplace=not torch.is_grad_enabled())

    def density_and_hidden(self, x: torch.Tensor):
        """Density (N,) of points and the trunk's hidden features (M, hidden) of the M
        points inside the box, with their mask (N,): outside it the density is zero and
        no feature is read."""
        xn = self.normalise(x)
        inside = (xn.abs() <= 1.0).all(dim=1)
        rho = torch.zeros(len(x), dtype=x.dtype, device=x.device)
        # In place without autograd: the linear layer's fresh output, one (M, hidden) pass
        # and allocation less (queries' largest temporaries).
        h = F.relu(self.trunk(self.features(xn[inside])), inplace=not torch.is_grad_enabled())
        rho[inside] = F.softplus(self.density_head(h)[:, 0])
        return rho, h, inside

    def color_and_variance(self, h: torch.Tensor, d: torch.Tensor):
        """Colour (N, 3) and colour variance (N,) of points with trunk features h seen along d."""
        out = self.color_head(F.relu(self.color_hidden(torch.cat([h, d], dim=1)),
                                     inplace=not torch.is_grad_enabled()))
        return torch.sigmoid(out[:, :3]), F.softplus(out[:, 3]) + self.min_variance

    def variance(self, h: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        """The colour variance (N,) of points with trunk features h seen along d."""
        c = F.relu(self.color_hidden(torch.cat([h, d], dim=1)), inplace=not torch.is_grad_enabled())
        return F.softplus(c @ self.color_head.weight[3] + self.color_head.bias[3]) + self.min_variance


def nchw(plane: torch.Tensor) -> torch.Tensor:
    """A plane stored (1, H, W, C) as the (1, C, H, W) view ``grid_sample`` reads."""
    return plane.permute(0, 3, 1, 2)


def _hwc(plane: torch.Tensor) -> np.ndarray | None:
    """A (1, H, W, C) contiguous CPU float32 plane as its (H, W, C) numpy view (shared
    memory), or None where it is not one."""
    if (plane.device.type != "cpu" or plane.dtype != torch.float32 or plane.dim() != 4
            or not plane.is_contiguous()):
        return None
    return plane.detach().numpy()[0]


def _compiled_planes(planes, xn: torch.Tensor) -> bool:
    """Whether :class:`_PlaneFeatures` can read ``planes`` at ``xn``: contiguous CPU float32
    tensors, no gradient asked for the coordinates."""
    return (xn.device.type == "cpu" and xn.dtype == torch.float32 and not xn.requires_grad
            and all(_hwc(p) is not None for p in planes))


class _PlaneFeatures(torch.autograd.Function):
    """``TriPlaneField.features`` by :mod:`gainfield.plane_sample`: forward (N, levels x C),
    backward the planes' gradients only (the coordinates take none)."""

    PAIRS = ((0, 1), (0, 2), (1, 2))

    @staticmethod
    def _coords(xn):
        x = np.ascontiguousarray(xn.detach().numpy().T)      # (3, N): one contiguous axis each
        return [(x[a], x[b]) for a, b in _PlaneFeatures.PAIRS]

    @staticmethod
    def forward(ctx, xn, *planes):
        from gainfield import plane_sample

        coords = _PlaneFeatures._coords(xn)
        C = planes[0].shape[3]
        out = np.empty((len(xn), C * (len(planes) // 3)), np.float32)
        for i, plane in enumerate(planes):
            u, v = coords[i % 3]
            plane_sample.forward(_hwc(plane), u, v, out, C * (i // 3), i % 3 > 0)
        ctx.coords = coords               # the backward's taps: no second transpose of xn
        ctx.shapes = [p.shape for p in planes]
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx, grad_out):
        import numba

        from gainfield import plane_sample

        coords = ctx.coords
        g = np.ascontiguousarray(grad_out.detach().numpy(), np.float32)
        grads = []
        for i, shape in enumerate(ctx.shapes):
            if not ctx.needs_input_grad[1 + i]:
                grads.append(None)
                continue
            grad = torch.zeros(shape)
            u, v = coords[i % 3]
            # One band of rows a thread (any number of bands gives the same sums).
            plane_sample.backward(g, shape[3] * (i // 3), u, v, _hwc(grad), numba.get_num_threads())
            grads.append(grad)
        return (None, *grads)


def _old_plane_layout(t: torch.Tensor, shape, folder) -> torch.Tensor:
    """A plane (or its Adam moment) saved (1, C, H, W) as today's (1, H, W, C) ``shape``."""
    if t.dim() != 4 or t.permute(0, 2, 3, 1).shape != shape:
        raise ValueError(f"{folder}/nerf.pt: a plane of shape {tuple(t.shape)} where the model "
                         f"has {tuple(shape)} (1, H, W, C) or its (1, C, H, W)")
    return t.permute(0, 2, 3, 1).contiguous()


def sample_depths(z_guess: torch.Tensor, cfg: NerfConfig, generator: torch.Generator | None,
                  near: float | None = None, far: float | None = None) -> torch.Tensor:
    """Sample z-depths (R, n_coarse + n_surface), sorted, for rays with guesses (R,).

    A finite guess places ``n_surface`` samples stratified in +-surface_band around it;
    a non-finite guess (no return, unknown) spreads them over [near, far] too.  With a
    generator the strata are jittered (training), without it they are midpoints (query).
    """
    near = cfg.near if near is None else near
    far = cfg.far if far is None else far
    R = z_guess.shape[0]
    dev = z_guess.device

    def strata(n, a, b):
        edges = torch.linspace(0.0, 1.0, n + 1, device=dev)[:-1]
        if generator is None:
            u = edges + 0.5 / n
            u = u.expand(R, n)
        else:
            u = edges + torch.rand(R, n, generator=generator, device="cpu").to(dev) / n
        return a[:, None] + (b - a)[:, None] * u

    a = torch.full((R,), near, device=dev)
    b = torch.full((R,), far, device=dev)
    coarse = strata(cfg.n_coarse, a, b)
    if cfg.n_surface == 0:
        return coarse
    known = torch.isfinite(z_guess)
    zg = torch.where(known, z_guess, torch.full_like(z_guess, 0.5 * (near + far)))
    sa = torch.where(known, (zg - cfg.surface_band).clamp(min=near), a)
    sb = torch.where(known, (zg + cfg.surface_band).clamp(max=far), b)
    surface = strata(cfg.n_surface, sa, sb)
    z, _ = torch.sort(torch.cat([coarse, surface], dim=1), dim=1)
    return z


@dataclasses.dataclass
class RenderOut:
    rgb: torch.Tensor        # (R, 3), background composited
    depth: torch.Tensor      # (R,) expected z-depth of the opaque part
    variance: torch.Tensor   # (R,) composited colour variance sum_i W_i sigma_i^2 (+ bg)
    opacity: torch.Tensor    # (R,) sum_i W_i
    weights: torch.Tensor    # (R, S)
    z: torch.Tensor          # (R, S)


def _deltas(z: torch.Tensor, norms: torch.Tensor) -> torch.Tensor:
    """Metric lengths (R, S) of the intervals that z-depths z (R, S) start, along rays whose
    directions have lengths ``norms`` (R, 1); the last interval is 1 mm."""
    return torch.cat([z[:, 1:] - z[:, :-1], torch.full_like(z[:, :1], 1e-3)], dim=1) * norms


def _weights(rho: torch.Tensor, z: torch.Tensor, norms: torch.Tensor) -> torch.Tensor:
    """Compositing weights (R, S) of densities rho (R, S) at z-depths z along rays whose
    directions have lengths ``norms`` (R, 1)."""
    alpha = 1.0 - torch.exp(-rho * _deltas(z, norms))
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], dim=1),
                          dim=1)[:, :-1]
    return alpha * trans


@torch.no_grad()
def add_tv_gradient(planes, weight: float, compiled: bool | None = None) -> float:
    """Adds ``weight`` x the gradient of the planes' total variation to their ``.grad`` and
    returns the total variation: for each plane (1, H, W, C) the mean squared difference of
    neighbouring texels along H plus that along W, summed over the planes.  What autograd
    computes for that sum (the tests compare them), without its graph: one difference
    tensor a plane and axis instead of the squares' and the means' forward and backward
    temporaries over the 6.3 M texels of the fine planes (a step 2x slower with autograd);
    on the CPU one compiled pass a plane (:mod:`gainfield.plane_tv`), elsewhere torch's ops."""
    from gainfield.plane_tv import tv_gradient

    total = 0.0
    for plane in planes:
        if plane.grad is None:
            plane.grad = torch.zeros_like(plane)
        _, h, w, c = plane.shape
        p, g = _hwc(plane), _hwc(plane.grad)
        if compiled is not False and p is not None and g is not None:
            ny, nx = max(1, c * (h - 1) * w), max(1, c * h * (w - 1))
            sums = tv_gradient(p, g, weight / ny, weight / nx)
            total += float(sums[:, 0].sum()) / ny + float(sums[:, 1].sum()) / nx
            continue
        for dim in (1, 2):
            n = plane.size(dim)
            if n < 2:
                continue
            diff = plane.narrow(dim, 1, n - 1) - plane.narrow(dim, 0, n - 1)
            flat = diff.reshape(-1)
            total += float(torch.dot(flat, flat)) / flat.numel()
            diff.mul_(2.0 * weight / flat.numel())
            plane.grad.narrow(dim, 1, n - 1).add_(diff)
            plane.grad.narrow(dim, 0, n - 1).sub_(diff)
    return total


DEPTHS = ("expected", "median")


def median_depth(weights: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """The depth (R,) of the first sample at which a ray's accumulated weight reaches one
    half (weights, z: (R, S)); the last sample's where it never does (an opacity below one
    half, which a render reports as no surface)."""
    idx = (weights.cumsum(dim=1) < 0.5).sum(dim=1).clamp(max=z.shape[1] - 1)
    return z.gather(1, idx[:, None])[:, 0]


def render_rays(field: TriPlaneField, origins: torch.Tensor, dirs: torch.Tensor,
                z: torch.Tensor, background: torch.Tensor, weighted: bool = True,
                min_weight: float = 0.0, color: bool = True) -> RenderOut:
    """Composites the field along rays ``origins + z * dirs`` (dirs with unit z in the
    camera, so z is the camera's z-depth; metric spacing is dz * |dir|).

    ``min_weight`` > 0 (queries only: without gradients, ``weighted``): the density first,
    then the colour branch only at samples of weight above it and no feature read outside
    the field's box; the skipped samples' colour and variance count as zero, which changes
    a ray's colour by at most S x ``min_weight`` and leaves its depth and opacity exact.
    ``color=False`` (with ``min_weight`` > 0): no colour branch at all, the depth and opacity
    only (colour and variance zero, the background composited): what a surface needs."""
    R, S = z.shape
    norms = dirs.norm(dim=1, keepdim=True)
    pts = origins[:, None, :] + z[..., None] * dirs[:, None, :]
    unit = (dirs / norms)[:, None, :].expand(R, S, 3)
    if min_weight > 0 and weighted and not torch.is_grad_enabled():
        if not color:
            rho = field.density(pts.reshape(-1, 3))
            w = _weights(rho.view(R, S), z, norms)
            opacity = w.sum(dim=1)
            depth = (w * z).sum(dim=1) / opacity.clamp(min=1e-6)
            rgb = (1.0 - opacity)[:, None] * background
            return RenderOut(rgb, depth, torch.zeros_like(depth), opacity, w, z)
        w, keep, h, d, planar = _weighted_samples(field, pts.reshape(-1, 3), unit.reshape(-1, 3), z, norms,
                                                  min_weight)
        rgb, var = field.color_from_features(h, d) if planar else field.color_and_variance(h, d)
        wk = w.reshape(-1)[keep]
        ray = keep.nonzero()[:, 0] // S
        color = torch.zeros(R, 3, dtype=z.dtype, device=z.device).index_add_(0, ray, wk[:, None] * rgb)
        variance = torch.zeros(R, dtype=z.dtype, device=z.device).index_add_(0, ray, wk * var)
    else:
        rgb, var, rho = field(pts.reshape(-1, 3), unit.reshape(-1, 3))
        rgb, var, rho = rgb.view(R, S, 3), var.view(R, S), rho.view(R, S)
        w = _weights(rho, z, norms)
        color = (w[..., None] * rgb).sum(dim=1)
        variance = (w * var).sum(dim=1) if weighted else var.sum(dim=1)
    opacity = w.sum(dim=1)
    color = color + (1.0 - opacity)[:, None] * background
    depth = (w * z).sum(dim=1) / opacity.clamp(min=1e-6)
    return RenderOut(color, depth, variance, opacity, w, z)


def _weighted_samples(field: TriPlaneField, pts: torch.Tensor, unit: torch.Tensor, z: torch.Tensor,
                      norms: torch.Tensor, min_weight: float):
    """The density at every sample, then what the colour branch needs at the samples of
    weight above ``min_weight`` only: (weights (R, S), that mask (R * S,), their trunk
    features, their unit directions, False), or on the CPU their plane features in place of
    the trunk's and True (:meth:`TriPlaneField.density_and_features`). No feature is read
    outside the field's box."""
    R, S = z.shape
    compiled = field._compiled_query(pts)
    rho, h, inside = field.density_and_features(pts) if compiled else field.density_and_hidden(pts)
    w = _weights(rho.view(R, S), z, norms)
    keep = w.reshape(-1) > min_weight        # implies inside: outside the density is zero
    rows = torch.cumsum(inside, 0) - 1       # index of each inside point in h
    return w, keep, h[rows[keep]], unit[keep], compiled


def render_variance(field: TriPlaneField, origins: torch.Tensor, dirs: torch.Tensor,
                    z: torch.Tensor, min_weight: float = 1e-4) -> torch.Tensor:
    """The composited colour variance sum_i W_i sigma_i^2 of rays (R,), as
    ``render_rays(..., weighted=True).variance`` computes it, at about half its cost: the colour branch
    runs only where it can matter, at samples of weight above ``min_weight`` (the rest
    add at most S * min_weight * max sigma^2 to a ray), and no feature is read outside
    the field's box."""
    R, S = z.shape
    norms = dirs.norm(dim=1, keepdim=True)
    pts = (origins[:, None, :] + z[..., None] * dirs[:, None, :]).reshape(-1, 3)
    unit = (dirs / norms)[:, None, :].expand(R, S, 3).reshape(-1, 3)
    w, keep, h, d, planar = _weighted_samples(field, pts, unit, z, norms, min_weight)
    if planar:
        h = field.hidden(h)
    contrib = torch.zeros(R * S, dtype=z.dtype, device=z.device)
    contrib[keep] = w.reshape(-1)[keep] * field.variance(h, d)
    return contrib.view(R, S).sum(dim=1)


def camera_rays(camera: CameraModel, X_WC: np.ndarray, u: np.ndarray, v: np.ndarray):
    """World origins and directions (unit camera z) of pixels (u, v) of a view."""
    d_C = camera.pixel_rays(u, v)
    d_W = d_C @ X_WC[:3, :3].T
    o_W = np.broadcast_to(X_WC[:3, 3], d_W.shape)
    return o_W.astype(np.float32), d_W.astype(np.float32)


class Nerf:
    """The online NeRF: a field, its optimiser and the keyframes it trains on."""

    def __init__(self, lo, hi, cfg: NerfConfig = NerfConfig()):
        self.cfg = cfg
        self.device = cfg.torch_device()
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.field = TriPlaneField(lo, hi, cfg, self.generator).to(self.device)
        plane_params = list(self.field.planes.parameters())
        mlp_params = [p for n, p in self.field.named_parameters() if not n.startswith("planes")]
        groups = [{"params": plane_params, "lr": cfg.lr_planes},
                  {"params": mlp_params, "lr": cfg.lr_mlp}]
        try:  # the fused kernel is 5x faster on the CPU for the 6.7 M plane parameters
            self.optimizer = torch.optim.Adam(groups, eps=1e-12, fused=True)
        except (RuntimeError, TypeError):
            self.optimizer = torch.optim.Adam(groups, eps=1e-12)
        self.background = torch.tensor(cfg.background, dtype=torch.float32, device=self.device)
        self.keyframes: list[Keyframe] = []
        self.iteration = 0
        self.skipped_steps = 0
        self.version = 0
        self._grid = None
        self._grid_version = None
        self.last_loss = float("nan")
        self.last_psnr = float("nan")

    # -- data ------------------------------------------------------------------------------
    def add_keyframe(self, keyframe: Keyframe) -> None:
        self.keyframes.append(keyframe)

    def _batch(self, n: int):
        """n rays: half from the newest keyframes, half from all (uniform pixels)."""
        K = len(self.keyframes)
        recent = min(self.cfg.recent_keyframes, K)
        n_recent = 0 if recent <= 0 else (n // 2 if K > recent else n)
        ks = np.concatenate([self.rng.integers(K - recent, K, n_recent),
                             self.rng.integers(0, K, n - n_recent)])
        o, d, rgb, depth = [], [], [], []
        for k in np.unique(ks):
            kf = self.keyframes[k]
            m = int((ks == k).sum())
            u = self.rng.integers(0, kf.width, m)
            v = self.rng.integers(0, kf.height, m)
            oo, dd = camera_rays(kf.camera(), kf.X_WC, u.astype(float), v.astype(float))
            o.append(oo)
            d.append(dd)
            rgb.append(kf.rgb[v, u].astype(np.float32) / 255.0)
            depth.append(kf.depth[v, u])
        t = lambda a: torch.from_numpy(np.concatenate(a)).to(self.device)  # noqa: E731
        return t(o), t(d), t(rgb), t(depth)

    # -- training ---------------------------------------------------------------------------
    def train_step(self) -> float:
        """One optimisation step on a batch; returns the loss (NaN/inf: step skipped)."""
        if not self.keyframes:
            raise RuntimeError("Nerf.train_step: no keyframes to train on")
        cfg = self.cfg
        o, d, rgb_gt, depth_gt = self._batch(cfg.rays_per_step)
        valid = torch.isfinite(depth_gt) & (depth_gt > cfg.near) & (depth_gt < cfg.far)
        guess = torch.where(valid, depth_gt, torch.full_like(depth_gt, float("inf")))
        z = sample_depths(guess, cfg, self.generator)
        out = render_rays(self.field, o, d, z, self.background, cfg.weighted_uncertainty)
        err2 = ((out.rgb - rgb_gt) ** 2).sum(dim=1)
        if self.iteration < cfg.mse_warmup:
            color_loss = err2.mean() / 3.0
        else:
            s = out.variance + (1.0 - out.opacity).clamp(min=0.0) * cfg.min_variance + 1e-6
            color_loss = (0.5 * torch.log(s) + 0.5 * err2 / (3.0 * s)).mean()
        depth_loss = torch.zeros((), device=self.device)
        if valid.any():
            depth_loss = (out.depth[valid] - depth_gt[valid]).abs().mean() / cfg.far
        in_front = out.z < (depth_gt[:, None] - cfg.surface_band)
        in_front = in_front & valid[:, None]
        free_loss = (out.weights * in_front).sum(dim=1).mean()
        if (~valid).any():
            free_loss = free_loss + out.opacity[~valid].mean()
        loss = color_loss + cfg.w_depth * depth_loss + cfg.w_free * free_loss
        value = float(loss.detach())
        if not math.isfinite(value):
            self.skipped_steps += 1
            self.optimizer.zero_grad(set_to_none=True)
            return value
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.w_tv > 0:   # finite planes (a non-finite step never updates them): a finite TV
            value += cfg.w_tv * add_tv_gradient(self.field.planes, cfg.w_tv)
        self.optimizer.step()
        self.iteration += 1
        self.version += 1
        self.last_loss = value
        mse = float(err2.detach().mean()) / 3.0
        self.last_psnr = -10.0 * math.log10(max(mse, 1e-12))
        return value

    def train(self, iterations: int, lr_end: float = 1.0, decay_fraction: float = 1.0) -> list[float]:
        """``iterations`` training steps; with ``lr_end`` < 1 the learning rates decay
        geometrically from their base values to ``lr_end`` times those over the last
        ``decay_fraction`` of the steps (an annealed final training: the last steps settle
        instead of jittering at the base rate), and are back at their base values afterwards."""
        if not 0.0 < lr_end <= 1.0:
            raise ValueError(f"Nerf.train: lr_end must be in (0, 1], got {lr_end}")
        if not 0.0 < decay_fraction <= 1.0:
            raise ValueError(f"Nerf.train: decay_fraction must be in (0, 1], got {decay_fraction}")
        decay = int(round(decay_fraction * iterations)) if lr_end < 1.0 else 0
        start = iterations - decay
        base = [g["lr"] for g in self.optimizer.param_groups]
        losses = []
        try:
            for k in range(iterations):
                if decay > 1 and k >= start:
                    for g, lr in zip(self.optimizer.param_groups, base):
                        g["lr"] = lr * lr_end ** ((k - start) / (decay - 1))
                losses.append(self.train_step())
        finally:
            for g, lr in zip(self.optimizer.param_groups, base):
                g["lr"] = lr
        return losses

    # -- queries ------------------------------------------------------------------------------
    @torch.no_grad()
    def render(self, camera: CameraModel, X_WC: np.ndarray, depth_guess: np.ndarray | None = None,
               chunk: int = 8192, refine: bool = True, color: bool = True,
               compiled: bool | None = None, depth: str = "expected") -> dict:
        """Rendered rgb (H, W, 3) uint8, depth (H, W) float32 and variance (H, W) of a view.

        ``depth_guess`` (H, W) places the surface samples (e.g. the TSDF's ray cast), or is
        a function ``(u, v) -> depths`` (see :meth:`render_pixels`);
        without it, every sample is stratified over [near, far].  With ``refine`` a first
        pass of ``refine_samples`` stratified samples finds the field's own depth, which
        replaces the guess where the field is opaque there (hierarchical sampling: a coarse
        map's error cannot hide the surface the NeRF learned).
        ``depth``: ``expected`` (the weights' mean depth) or ``median`` (:func:`median_depth`:
        the surface a mesh fuses, not pulled by a faint floater in front or a wall behind).
        """
        v, u = np.mgrid[0:camera.height, 0:camera.width]
        g = depth_guess if depth_guess is None or callable(depth_guess) else \
            np.asarray(depth_guess, np.float32).ravel()
        out = self.render_pixels(camera, X_WC, u.ravel(), v.ravel(), g, chunk=chunk, refine=refine,
                                 color=color, compiled=compiled, depth=depth)
        H, W = camera.height, camera.width
        return {"rgb": out["rgb"].reshape(H, W, 3), "depth": out["depth"].reshape(H, W),
                "variance": out["variance"].reshape(H, W)}

    @torch.no_grad()
    def render_pixels(self, camera: CameraModel, X_WC: np.ndarray, u: np.ndarray, v: np.ndarray,
                      depth_guess: np.ndarray | None = None, chunk: int = 8192,
                      refine: bool = True, color: bool = True, compiled: bool | None = None,
                      depth: str = "expected") -> dict:
        """:meth:`render` for the pixels (u, v) only (flat arrays: rgb (N, 3) uint8,
        depth (N,), variance (N,)); ``depth_guess`` (N,) for those pixels, or a function
        ``(u, v) -> depths`` asked only for the pixels where the field's own depth search
        (``refine``) found no surface.
        ``color=False``: the depth only (the same depth; no colour branch, rgb the background
        over the transparent part, variance zero)."""
        if depth not in DEPTHS:
            raise ValueError(f"Nerf.render: depth must be one of {', '.join(DEPTHS)}, got '{depth}'")
        median = depth == "median"
        u, v = np.asarray(u, float).ravel(), np.asarray(v, float).ravel()
        o, d = camera_rays(camera, X_WC, u, v)
        n = len(o)
        lazy = callable(depth_guess)
        g = (np.full(n, np.inf, np.float32) if depth_guess is None or lazy
             else np.asarray(depth_guess, np.float32).ravel())
        rgb, depths, var = [], [], []
        qcfg = self.query_config()
        fused = (compiled is not False and qcfg.render_min_weight > 0 and qcfg.weighted_uncertainty
                 and self.field.fused_query(torch.empty(0, 3, device=self.device)))
        # the empty-cell skip's grid: the depth search's, built once per model version
        grid = (self.density_grid()[0, 0] if fused and qcfg.occupancy_voxel > 0 and qcfg.render_skip_density > 0
                else None)
        for a in range(0, n, chunk):
            oo = torch.from_numpy(np.ascontiguousarray(o[a:a + chunk])).to(self.device)
            dd = torch.from_numpy(np.ascontiguousarray(d[a:a + chunk])).to(self.device)
            gg = torch.from_numpy(g[a:a + chunk]).to(self.device)
            if refine:
                gg = self._own_depth(oo, dd, gg)
            if lazy:  # the guess only where the field's own search found no surface
                need = ~torch.isfinite(gg)
                if need.any():
                    idx = need.nonzero()[:, 0].cpu().numpy()
                    fill = np.asarray(depth_guess(u[a:a + chunk][idx], v[a:a + chunk][idx]), np.float32)
                    gg[need] = torch.from_numpy(fill).to(self.device)
            if fused:
                c, dep, vv, opacity = self.field.render_query(oo, dd, gg, qcfg, self.background, color, grid,
                                                              median)
            else:
                out = render_rays(self.field, oo, dd, sample_depths(gg, qcfg, None),
                                  self.background, qcfg.weighted_uncertainty, qcfg.render_min_weight,
                                  color=color or qcfg.render_min_weight <= 0)
                c, vv, opacity = out.rgb, out.variance, out.opacity
                dep = median_depth(out.weights, out.z) if median else out.depth
            rgb.append(c.cpu())
            depths.append(torch.where(opacity > 0.5, dep, torch.full_like(dep, float("inf"))).cpu())
            var.append(vv.cpu())
        rgb = (torch.cat(rgb).clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)
        return {"rgb": rgb, "depth": torch.cat(depths).numpy().astype(np.float32),
                "variance": torch.cat(var).numpy()}

    def query_config(self) -> NerfConfig:
        """The config a query render samples with: ``query_coarse`` / ``query_surface``
        strata in place of the training's (where > 0)."""
        c = self.cfg
        return dataclasses.replace(c, n_coarse=c.query_coarse if c.query_coarse > 0 else c.n_coarse,
                                   n_surface=c.query_surface if c.query_surface > 0 else c.n_surface)

    def _own_depth(self, o: torch.Tensor, d: torch.Tensor, guess: torch.Tensor,
                   samples: int = 48) -> torch.Tensor:
        """The depth where the field's accumulated opacity passes one half, where the field
        is opaque (> 0.5) along the ray; elsewhere the given guess.

        With ``cfg.occupancy_voxel`` > 0 the density comes from a grid of the field's
        density at that spacing (built once per model version, read trilinearly at
        ``occupancy_samples`` points a ray: the occupancy-grid idea of instant-NGP and
        nerfacc, ~4x cheaper a ray than querying the field); with 0, from ``samples``
        direct density queries (no colour branch)."""
        if self.cfg.occupancy_voxel > 0:
            cfg = dataclasses.replace(self.cfg, n_coarse=self.cfg.occupancy_samples, n_surface=0)
            z = sample_depths(torch.full_like(guess, float("inf")), cfg, None)
            return self._march_grid(o, d, z, guess)
        else:
            cfg = dataclasses.replace(self.cfg, n_coarse=samples, n_surface=0)
            z = sample_depths(torch.full_like(guess, float("inf")), cfg, None)
            pts = o[:, None, :] + z[..., None] * d[:, None, :]
            rho = self.field.density(pts.reshape(-1, 3)).view(z.shape)
        opacity = 1.0 - torch.exp(-torch.cumsum(rho * _deltas(z, d.norm(dim=1, keepdim=True)), dim=1))
        idx = torch.searchsorted(opacity.contiguous(), torch.full_like(opacity[:, :1], 0.5))
        idx = idx.clamp(max=z.shape[1] - 1)
        own = torch.gather(z, 1, idx)[:, 0]
        return torch.where(opacity[:, -1] > 0.5, own, guess)

    def _march_grid(self, o: torch.Tensor, d: torch.Tensor, z: torch.Tensor, guess: torch.Tensor,
                    chunk: int = 32, compiled: bool | None = None) -> torch.Tensor:
        """:meth:`_own_depth` on the density grid, read ``chunk`` samples at a time: a ray
        stops being read once its opacity has passed one half, or once its remaining
        samples lie outside the grid's reach (the box grown by one cell, beyond which the
        trilinear read is zero). The optical depth accumulates in the same order as one
        cumulative sum over the whole ray, so the result is the full search's (the tests
        compare them). On the CPU (``compiled`` None or True) one compiled loop walks the
        rays (:mod:`gainfield.grid_march`, ~2x faster; the same result, which the tests
        check); elsewhere, or with ``compiled=False``, torch reads the chunks."""
        R, S = z.shape
        deltas = _deltas(z, d.norm(dim=1, keepdim=True))
        grid = self.density_grid()
        lo, hi = self.field.lo, self.field.hi
        cell = (hi - lo) / torch.tensor(grid.shape[:1:-1], dtype=lo.dtype, device=lo.device).sub(1).clamp(min=1)
        t1 = (lo - cell - o) / d                     # slab crossings (inf / nan where d = 0)
        t2 = (hi + cell - o) / d
        far_face = torch.maximum(t1, t2)
        inside_slab = (o >= lo - cell) & (o <= hi + cell)
        far_face = torch.where(d == 0, torch.where(inside_slab, torch.full_like(far_face, float("inf")),
                                                   torch.full_like(far_face, -float("inf"))), far_face)
        z_exit = far_face.min(dim=1).values          # beyond it every read is zero
        if compiled or (compiled is None and grid.device.type == "cpu"):
            from gainfield import grid_march

            def f32(t):
                return np.ascontiguousarray(t.detach().cpu().numpy(), np.float32)

            return torch.from_numpy(grid_march.march(
                f32(grid[0, 0]), f32(lo), f32(hi), f32(o), f32(d), f32(z), f32(deltas), f32(z_exit),
                f32(guess), chunk, grid_march.opacity_half_threshold())).to(guess.device)
        out = guess.clone()
        tau = torch.zeros(R, 1, dtype=z.dtype, device=z.device)
        rays = torch.arange(R, device=z.device)
        for a in range(0, S, chunk):
            live = z[rays, a] <= z_exit[rays]
            rays, tau = rays[live], tau[live]
            if len(rays) == 0:
                break
            zc = z[rays, a:a + chunk]
            pts = o[rays, None, :] + zc[..., None] * d[rays, None, :]
            rho = self._grid_density(pts.reshape(-1, 3)).view(zc.shape)
            tau_c = torch.cumsum(torch.cat([tau, rho * deltas[rays, a:a + chunk]], dim=1), dim=1)[:, 1:]
            passed = (1.0 - torch.exp(-tau_c)) >= 0.5
            hit = passed.any(dim=1)
            first = passed.to(torch.uint8).argmax(dim=1)
            out[rays[hit]] = zc[hit, first[hit]]
            rays, tau = rays[~hit], tau_c[~hit, -1:]
        return out

    def _grid_density(self, x: torch.Tensor) -> torch.Tensor:
        """Trilinear reads of the density grid (0 outside the field's box)."""
        grid = self.density_grid()
        xn = self.field.normalise(x)
        vals = F.grid_sample(grid, xn.view(1, 1, 1, -1, 3), mode="bilinear",
                             padding_mode="zeros", align_corners=True)
        return vals.view(-1)

    @torch.no_grad()
    def density_grid(self) -> torch.Tensor:
        """The field's density at the nodes of a grid of ``cfg.occupancy_voxel`` over its box,
        shaped (1, 1, Nz, Ny, Nx) for ``grid_sample``; rebuilt when the model changed."""
        if getattr(self, "_grid_version", None) == self.version and self._grid is not None:
            return self._grid
        lo = self.field.lo.cpu().numpy().astype(float)
        hi = self.field.hi.cpu().numpy().astype(float)
        n = np.maximum(2, np.ceil((hi - lo) / self.cfg.occupancy_voxel).astype(int) + 1)
        axes = [torch.linspace(float(lo[k]), float(hi[k]), int(n[k]), device=self.device) for k in range(3)]
        out = torch.empty(int(n[2]), int(n[1]), int(n[0]), device=self.device)
        gy, gx = torch.meshgrid(axes[1], axes[0], indexing="ij")
        plane = torch.stack([gx.reshape(-1), gy.reshape(-1), torch.zeros(gx.numel(), device=self.device)], 1)
        for k in range(int(n[2])):
            plane[:, 2] = axes[2][k]
            out[k] = self.field.density(plane).view(int(n[1]), int(n[0]))
        self._grid = out[None, None]
        self._grid_version = self.version
        return self._grid
    @torch.no_grad()
    def view_uncertainty(self, camera: CameraModel, poses, depth_guesses=None,
                         num_rays: int | None = None, chunk_rays: int = 32768) -> np.ndarray:
        """Neural uncertainty sigma_v^2 = (1/R) sum_r sum_i W_ri sigma_ri^2 of each view.

        ``poses`` (V, 4, 4); ``depth_guesses`` (V, R) z-depths for the rays (e.g. the TSDF's
        ray cast; NaN/inf for none).  The R pixels are a seeded sample shared by all views,
        so views are compared on the same pixels; the result is the same whether views are
        asked one at a time or together.
        """
        R = num_rays or self.cfg.uncertainty_rays
        poses = np.asarray(poses, float).reshape(-1, 4, 4)
        u, v = self.uncertainty_pixels(camera, R)
        d_C = camera.pixel_rays(u, v)                     # camera_rays of every view at once
        d = np.einsum("rj,vij->vri", d_C, poses[:, :3, :3]).reshape(-1, 3).astype(np.float32)
        o = np.repeat(poses[:, :3, 3], R, axis=0).astype(np.float32)
        g = (np.full(len(o), np.inf, np.float32) if depth_guesses is None
             else np.asarray(depth_guesses, np.float32).reshape(-1))
        out = []
        for a in range(0, len(o), chunk_rays):
            oo = torch.from_numpy(o[a:a + chunk_rays]).to(self.device)
            dd = torch.from_numpy(d[a:a + chunk_rays]).to(self.device)
            z = sample_depths(torch.from_numpy(g[a:a + chunk_rays]).to(self.device), self.cfg, None)
            if self.cfg.weighted_uncertainty:
                var = render_variance(self.field, oo, dd, z, self.cfg.uncertainty_min_weight)
            else:
                var = render_rays(self.field, oo, dd, z, self.background, False).variance
            out.append(var.cpu())
        return torch.cat(out).numpy().reshape(len(poses), R).mean(axis=1)

    def uncertainty_pixels(self, camera: CameraModel, num_rays: int):
        rng = np.random.default_rng(12345)
        return (rng.uniform(-0.5, camera.width - 0.5, num_rays),
                rng.uniform(-0.5, camera.height - 0.5, num_rays))

    @torch.no_grad()
    def mesh(self, lo, hi, resolution: float, level: float | None = None, chunk: int = 262144):
        """Marching-cubes surface (trimesh) of the density inside [lo, hi] on a grid of
        ``resolution`` metres; ``level`` is the density iso-value (default: the density at
        which a 1 cm step is 50% opaque... scaled to the grid: ln 2 / resolution)."""
        import trimesh
        from skimage import measure

        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        n = np.maximum(2, np.ceil((hi - lo) / resolution).astype(int) + 1)
        axes = [np.linspace(lo[k], hi[k], n[k]) for k in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.float32)
        rho = []
        for a in range(0, len(grid), chunk):
            rho.append(self.field.density(torch.from_numpy(grid[a:a + chunk]).to(self.device)).cpu())
        vol = torch.cat(rho).numpy().reshape(*n)
        level = math.log(2.0) / resolution if level is None else level
        if vol.max() < level or vol.min() > level:
            return trimesh.Trimesh()
        spacing = tuple((hi - lo) / (n - 1))
        verts, faces, _, _ = measure.marching_cubes(vol, level=level, spacing=spacing)
        return trimesh.Trimesh(verts + lo, faces, process=False)

    # -- persistence ----------------------------------------------------------------------------
    def save(self, folder: Path) -> None:
        """Model, optimiser, counters, random states and keyframes, to resume a mission."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        torch.save({"field": self.field.state_dict(), "optimizer": self.optimizer.state_dict(),
                    "iteration": self.iteration, "skipped_steps": self.skipped_steps,
                    "version": self.version, "config": dataclasses.asdict(self.cfg),
                    "torch_rng": self.generator.get_state(),
                    "numpy_rng": self.rng.bit_generator.state}, folder / "nerf.pt")
        for kf in self.keyframes:
            kf.save(folder / "keyframes")

    @staticmethod
    def load(folder: Path, lo, hi) -> "Nerf":
        from gainfield.keyframe import load_keyframes

        folder = Path(folder)
        state = torch.load(folder / "nerf.pt", weights_only=False)
        cfg_dict = state["config"]
        cfg_dict["resolutions"] = tuple(cfg_dict["resolutions"])
        cfg_dict["background"] = tuple(cfg_dict["background"])
        for key in ("focus_lo", "focus_hi"):
            if key in cfg_dict:
                cfg_dict[key] = tuple(cfg_dict[key])
        nerf = Nerf(lo, hi, NerfConfig(**cfg_dict))
        field, optimizer = state["field"], state["optimizer"]
        planes = [p.shape for p in nerf.field.planes]
        if any(field[f"planes.{i}"].shape != s for i, s in enumerate(planes)):
            # Saved by a version that stored the planes (1, C, H, W): the same texels,
            # and Adam's moments of them, in today's (1, H, W, C).
            field = dict(field)
            for i, s in enumerate(planes):
                field[f"planes.{i}"] = _old_plane_layout(field[f"planes.{i}"], s, folder)
            for k in range(len(planes)):   # the planes are the optimiser's first parameters
                for key, value in optimizer["state"].get(k, {}).items():
                    if torch.is_tensor(value) and value.dim() == 4:
                        optimizer["state"][k][key] = _old_plane_layout(value, planes[k], folder)
        nerf.field.load_state_dict(field)
        nerf.optimizer.load_state_dict(optimizer)
        nerf.iteration = state["iteration"]
        nerf.skipped_steps = state["skipped_steps"]
        nerf.version = state["version"]
        nerf.generator.set_state(state["torch_rng"])
        nerf.rng.bit_generator.state = state["numpy_rng"]
        if (folder / "keyframes").is_dir():
            nerf.keyframes = load_keyframes(folder / "keyframes")
        return nerf


def field_box(scene) -> tuple[np.ndarray, np.ndarray]:
    """The box the field covers: flight volume and evaluation box, 1 m (or 5% of the size)
    larger on every side."""
    flo, fhi = scene.flight_bounds()
    elo, ehi = scene.evaluation_bounds()
    lo, hi = np.minimum(flo, elo), np.maximum(fhi, ehi)
    pad = max(1.0, 0.05 * float(np.max(hi - lo)))
    return lo - pad, hi + pad


def config_for_scene(scene, **overrides) -> NerfConfig:
    """Scene-scaled defaults: far plane from the depth range, surface band from the voxel."""
    p = scene.config.planning
    s = max(p.l_res / 0.1, 1e-3)
    lo, hi = field_box(scene)
    # render-time depth search grid: 0.4 voxel of the coarse TSDF (4 cm for the cabin,
    # chosen on validation views: +1.0 dB over 48 direct queries), at most ~16 M nodes
    occupancy = max(0.4 * p.l_res, float(np.prod(hi - lo) / 16e6) ** (1.0 / 3.0))
    from gainfield.metrics import evaluation_margin

    elo, ehi = scene.evaluation_bounds()
    margin = evaluation_margin(elo, ehi)
    base = dict(near=min(0.1 * s, p.d_n), far=max(p.d_f, scene.config.camera.depth_max * 0.8),
                surface_band=0.2 * s, background=tuple(scene.config.background_rgb),
                occupancy_voxel=occupancy,
                focus_lo=tuple(float(v) for v in np.asarray(elo, float) - margin),
                focus_hi=tuple(float(v) for v in np.asarray(ehi, float) + margin))
    base.update(overrides)
    return NerfConfig(**base)
