"""TraceVisualizer: draws the flown trace in Meshcat, live and in the HTML recording.

Every ``period`` s it appends the vehicle position; every ``chunk`` points it adds a
polyline segment ``/trace/<k>`` which, in a recording, becomes visible at the time it
was flown, so the replay shows the trace growing behind the vehicle.  (The flown
trajectory the results record is logged by a VectorLogSink: FlightStack.trajectory.)
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Rgba
from pydrake.systems.framework import LeafSystem


class TraceVisualizer(LeafSystem):
    def __init__(self, meshcat=None, period: float = 0.1, chunk: int = 10,
                 rgba: Rgba = Rgba(0.1, 0.4, 1.0, 1.0), line_width: float = 3.0,
                 recording: bool = False):
        super().__init__()
        self._meshcat = meshcat
        self._chunk = chunk
        self._rgba = rgba
        self._width = line_width
        self._recording = recording
        self.samples: list[tuple[float, float, float, float]] = []
        self._segments = 0
        self.state_input = self.DeclareVectorInputPort("state", 12)
        self.DeclarePeriodicPublishEvent(period, 0.0, self.Record)

    def reset(self) -> None:
        self.samples.clear()
        self._segments = 0

    def Record(self, context):
        x = self.state_input.Eval(context)
        self.samples.append((context.get_time(), float(x[0]), float(x[1]), float(x[2])))
        if self._meshcat is not None and len(self.samples) % self._chunk == 0:
            self._flush(context.get_time())

    def _flush(self, t: float) -> None:
        start = self._segments * self._chunk
        pts = np.array([s[1:] for s in self.samples[max(0, start - 1):]]).T
        if pts.shape[1] < 2:
            return
        path = f"/trace/{self._segments:05d}"
        self._meshcat.SetLine(path, pts, self._width, self._rgba)
        if self._recording:
            self._meshcat.SetProperty(path, "visible", False, 0.0)
            self._meshcat.SetProperty(path, "visible", True, t)
        self._segments += 1

    def finish(self, t: float) -> None:
        """Draws the last partial segment."""
        if self._meshcat is not None and len(self.samples) > self._segments * self._chunk:
            self._flush(t)
