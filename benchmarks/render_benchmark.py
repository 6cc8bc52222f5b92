"""RGB-D frame time at 400 x 400 for each shipped scene, with triangle and texture sizes.

    python benchmarks/render_benchmark.py [--frames 100]

Renders colour and depth for the scene's held-out views through the project's renderer
(Drake VTK on EGL) and prints ms per RGB-D frame (median and 90th percentile), plus the
scene's triangle count and texture pixels.  Goal: <= 20 ms per frame for cabin on 2 cores.
"""

import argparse
import time

import numpy as np
from PIL import Image

from gainfield.rendering import GroundTruthRenderer
from gainfield.scene import SHIPPED_SCENES, load_scene


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=100)
    args = parser.parse_args()
    print(f"{'scene':10s} {'triangles':>9s} {'textures':>8s} {'texture Mpx':>11s} "
          f"{'ms/frame (median)':>17s} {'p90':>6s}")
    for name in SHIPPED_SCENES:
        scene = load_scene(name)
        renderer = GroundTruthRenderer(scene)
        views = scene.heldout_views("validation")
        renderer.render(views[0])  # warm-up (loads textures)
        times = []
        for k in range(args.frames):
            t = time.perf_counter()
            renderer.render(views[k % len(views)])
            times.append(time.perf_counter() - t)
        textures = sorted((scene.source.parent / "textures").glob("*.png"))
        mpx = sum(np.prod(Image.open(p).size) for p in textures) / 1e6
        tri = len(scene.ground_truth_mesh().faces)
        print(f"{name:10s} {tri:9d} {len(textures):8d} {mpx:11.2f} "
              f"{1000 * np.median(times):17.1f} {1000 * np.percentile(times, 90):6.1f}")


if __name__ == "__main__":
    main()
