"""The keyframe: one captured RGB-D image with its pose, the currency of mapping and NeRF.

Plain numpy data (no Drake types) so that the mapper, the NeRF trainer, benchmarks and
saved missions all read it the same way.  Images are owned copies.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from PIL import Image

from gainfield.camera import CameraModel


@dataclasses.dataclass
class Keyframe:
    """An RGB-D keyframe.

    rgb: (H, W, 3) uint8.  depth: (H, W) float32, metres along the camera z axis, 0 or
    +inf where there is no return.  X_WC: (4, 4) pose of the camera frame C in the world
    W (Drake camera frame: +z forward, +x right, +y down).  K: (3, 3) intrinsics.  time:
    simulated seconds at capture.  index: order of capture in the mission.
    """

    rgb: np.ndarray
    depth: np.ndarray
    X_WC: np.ndarray
    K: np.ndarray
    time: float = 0.0
    index: int = 0

    def __post_init__(self):
        self.rgb = np.ascontiguousarray(self.rgb, dtype=np.uint8)
        self.depth = np.ascontiguousarray(self.depth, dtype=np.float32)
        self.X_WC = np.asarray(self.X_WC, dtype=float).reshape(4, 4)
        self.K = np.asarray(self.K, dtype=float).reshape(3, 3)
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3:
            raise ValueError(f"keyframe rgb must be (H, W, 3), got {self.rgb.shape}")
        if self.depth.shape != self.rgb.shape[:2]:
            raise ValueError(f"keyframe depth {self.depth.shape} does not match rgb "
                             f"{self.rgb.shape[:2]}")

    @property
    def height(self) -> int:
        return self.rgb.shape[0]

    @property
    def width(self) -> int:
        return self.rgb.shape[1]

    def camera(self) -> CameraModel:
        """The pinhole model of this keyframe (square pixels, centred principal point)."""
        import math

        return CameraModel(self.width, self.height,
                           2.0 * math.atan(0.5 * self.height / self.K[1, 1]))

    # -- files -------------------------------------------------------------------------
    def save(self, folder: Path) -> None:
        """Writes ``rgb_NNNN.png``, ``depth_NNNN.npy`` (float32 metres, lossless) and
        ``depth_NNNN.png`` (16-bit millimetres, for viewing) and ``frame_NNNN.json``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        tag = f"{self.index:04d}"
        Image.fromarray(self.rgb).save(folder / f"rgb_{tag}.png")
        np.save(folder / f"depth_{tag}.npy", self.depth)
        d = np.where(np.isfinite(self.depth), self.depth, 0.0)
        Image.fromarray(np.clip(d * 1000.0, 0, 65535).astype(np.uint16)).save(
            folder / f"depth_{tag}.png")
        (folder / f"frame_{tag}.json").write_text(json.dumps(
            {"index": self.index, "time": self.time, "X_WC": self.X_WC.tolist(),
             "K": self.K.tolist()}, indent=1))

    @staticmethod
    def load(folder: Path, index: int) -> "Keyframe":
        folder = Path(folder)
        tag = f"{index:04d}"
        meta = json.loads((folder / f"frame_{tag}.json").read_text())
        rgb = np.asarray(Image.open(folder / f"rgb_{tag}.png").convert("RGB"))
        depth = np.load(folder / f"depth_{tag}.npy")
        return Keyframe(rgb, depth, np.array(meta["X_WC"]), np.array(meta["K"]), meta["time"],
                        meta["index"])


def load_keyframes(folder: Path) -> list[Keyframe]:
    folder = Path(folder)
    indices = sorted(int(p.stem.split("_")[1]) for p in folder.glob("frame_*.json"))
    return [Keyframe.load(folder, i) for i in indices]
