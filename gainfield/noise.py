"""Depth noise models: zero-mean Gaussian noise whose standard deviation grows
quadratically with depth, sigma(z) = sigma0 + k2 * z^2 (metres).

Presets (datasheet figures used for the fit):

- ``realsense_l515``: Intel RealSense LiDAR Camera L515 datasheet (rev. 003, 2021),
  depth precision (1 sigma) <= 2.5 mm at 1 m and <= 15.5 mm at 9 m.  The quadratic
  through both points: sigma0 = 2.34 mm, k2 = 0.1625 mm/m^2.
- ``velodyne_vlp16``: Velodyne VLP-16 user manual, range accuracy "up to +-3 cm
  (typical)" over its 100 m range.  Taken as 1.5 cm at short range growing to 3 cm at
  100 m: sigma0 = 15 mm, k2 = 1.5e-6 m^-1.
- ``none``: no noise.

Invalid returns (0: too close, +inf: too far) stay invalid, and noise never turns a
valid return negative (it is clipped at a tenth of a millimetre).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class DepthNoiseModel:
    name: str
    sigma0: float  # m
    k2: float      # 1/m

    def sigma(self, depth: np.ndarray) -> np.ndarray:
        return self.sigma0 + self.k2 * np.square(depth)

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy copy of ``depth`` (float32); invalid pixels are left as they are."""
        d = np.array(depth, dtype=np.float32, copy=True)
        if self.sigma0 == 0.0 and self.k2 == 0.0:
            return d
        valid = np.isfinite(d) & (d > 0)
        z = d[valid].astype(np.float64)
        noisy = z + rng.standard_normal(z.shape) * self.sigma(z)
        d[valid] = np.maximum(noisy, 1e-4).astype(np.float32)
        return d


PRESETS = {
    "realsense_l515": DepthNoiseModel("realsense_l515", 2.34e-3, 1.625e-4),
    "velodyne_vlp16": DepthNoiseModel("velodyne_vlp16", 1.5e-2, 1.5e-6),
    "none": DepthNoiseModel("none", 0.0, 0.0),
}


def noise_preset(name: str) -> DepthNoiseModel:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown depth-noise preset '{name}'; expected one of "
                         f"{sorted(PRESETS)}") from None


def frame_rng(seed: int, time: float) -> np.random.Generator:
    """The generator for the frame rendered at simulated ``time``: a pure function of the
    seed and the time, so re-evaluating a frame gives the same noise."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, int(round(time * 1e6))])
