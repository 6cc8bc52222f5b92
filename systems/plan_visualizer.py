"""PlanVisualizer: draws each planning step in Meshcat when it is made.

Inputs: ``planner_diagnostics`` (Handle to the planner's step results, version = steps)
and ``occupancy_map`` (Handle to the TsdfVolume).  A periodic publish draws every step
not drawn yet, at the simulated time it sees it: the planned path (red), the candidate
views coloured by gain (viridis) and the occupancy map as it is then; in the recording,
each step's drawing appears at that time and the previous map is hidden.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from gainfield.plan import Handle


def point_cloud(points: np.ndarray, rgb: np.ndarray):
    from pydrake.perception import BaseField, Fields, PointCloud

    cloud = PointCloud(len(points), Fields(BaseField.kXYZs | BaseField.kRGBs))
    cloud.mutable_xyzs()[:] = points.T
    cloud.mutable_rgbs()[:] = rgb.T
    return cloud


class PlanVisualizer(LeafSystem):
    def __init__(self, meshcat, point_size: float = 0.06, period: float = 0.05):
        super().__init__()
        self._meshcat = meshcat
        self._point_size = float(point_size)
        self.drawn = 0
        self.diagnostics_input = self.DeclareAbstractInputPort("planner_diagnostics",
                                                               AbstractValue.Make(Handle()))
        self.map_input = self.DeclareAbstractInputPort("occupancy_map", AbstractValue.Make(Handle()))
        self.DeclarePeriodicPublishEvent(period, 0.0, self.Draw)

    def Draw(self, context):
        results = self.diagnostics_input.Eval(context)
        vol = self.map_input.Eval(context).obj
        while self.drawn < results.version:
            self.draw_step(results.obj[self.drawn], self.drawn, vol, context.get_time())
            self.drawn += 1

    def draw_step(self, r, k: int, vol, t: float) -> None:
        import matplotlib
        from pydrake.geometry import Rgba

        meshcat = self._meshcat
        base = f"/plans/step_{k:03d}"
        if len(r.path) > 1:
            meshcat.SetLine(f"{base}/path", r.path.T, 4.0, Rgba(1.0, 0.2, 0.2, 1.0))
        if r.samples is not None and len(r.samples):
            cmap = matplotlib.colormaps["viridis"]
            rgb = (255 * np.array([cmap(float(g))[:3] for g in r.sample_gains])).astype(np.uint8)
            meshcat.SetObject(f"{base}/candidates", point_cloud(r.samples, rgb),
                              point_size=self._point_size)
        occ = np.argwhere(vol.states() == 2) if vol is not None else np.zeros((0, 3))
        if len(occ):
            pts = vol.centers(occ)
            z = (pts[:, 2] - pts[:, 2].min()) / max(1e-6, np.ptp(pts[:, 2]))
            rgb = (255 * np.stack([0.3 + 0.6 * z, 0.3 + 0.2 * z, 0.9 - 0.5 * z], axis=1)).astype(np.uint8)
            meshcat.SetObject(f"/map/step_{k:03d}", point_cloud(pts, rgb), point_size=vol.voxel_size)
        for path in (base, f"/map/step_{k:03d}"):
            meshcat.SetProperty(path, "visible", False, 0.0)
            meshcat.SetProperty(path, "visible", True, t)
        if k > 0:
            meshcat.SetProperty(f"/map/step_{k - 1:03d}", "visible", False, t)
