"""The planning benchmarks' common setting: the cabin seen from half a ring.

``--keyframes`` views on half a ring (radius 3.6 m, 0.3 m above the scene centre) looking at
the cabin, fused into the coarse TSDF, and a NeRF trained ``--train`` steps on them.
"""

import argparse
import math
from dataclasses import dataclass

import numpy as np
import torch

from gainfield.camera import look_at, view_pose
from gainfield.keyframe import Keyframe
from gainfield.nerf import Nerf, config_for_scene, field_box
from gainfield.rendering import GroundTruthRenderer
from gainfield.scene import load_scene
from gainfield.tsdf import make_volume_factory


@dataclass
class HalfRing:
    scene: object
    cam: object
    center: np.ndarray
    volume: object
    nerf: Nerf
    lo: np.ndarray
    hi: np.ndarray


def parser(doc: str) -> argparse.ArgumentParser:
    """The arguments every planning benchmark takes (``--keyframes``, ``--train``, ``--threads``)."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument("--keyframes", type=int, default=8)
    p.add_argument("--train", type=int, default=300)
    p.add_argument("--threads", type=int, default=2)
    return p


def half_ring(keyframes: int, train: int, threads: int) -> HalfRing:
    torch.set_num_threads(threads)
    scene = load_scene("cabin")
    cam = scene.camera_model()
    r = GroundTruthRenderer(scene)
    c = np.array(scene.config.scene_center)
    vol = make_volume_factory(scene)()
    nerf = Nerf(*field_box(scene), config_for_scene(scene))
    for k in range(keyframes):
        a = math.pi * k / keyframes  # half a ring: one side of the cabin seen
        p = c + np.array([3.6 * math.cos(a), 3.6 * math.sin(a), 0.3])
        X = view_pose(p, *look_at(p, c))
        rgb, d = r.render(X)
        vol.integrate(d, cam, X)
        nerf.add_keyframe(Keyframe(rgb, d, X, cam.K, float(k), k))
    nerf.train(train)
    lo, hi = scene.flight_bounds()
    return HalfRing(scene, cam, c, vol, nerf, lo, hi)
