"""MissionRecorder: what a mission writes and shows while it flies, on a publish event.

Inputs: ``keyframes`` (Handle to the KeyframeLog, version = keyframes captured) and
``planner_diagnostics`` (Handle to the planner's step results, version = steps).  Every
``period`` simulated seconds it calls, with the keyframes and step count the Context
holds:

- ``on_keyframes(new_keyframes, t)`` with the keyframes captured since the last call (the
  mission saves them at once, so a killed run keeps them);
- ``on_steps(steps, t)`` when planning steps were added (the per-step quality curve);
- ``on_tick(captured, steps, t)`` every time (the progress bar).

The callbacks are the mission's; the system decides when they run (simulated time, so a
mission's record is the same however fast the machine is).
"""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from gainfield.plan import Handle


class MissionRecorder(LeafSystem):
    def __init__(self, period: float = 1.0, on_keyframes=None, on_steps=None, on_tick=None):
        super().__init__()
        self._on_keyframes = on_keyframes
        self._on_steps = on_steps
        self._on_tick = on_tick
        self.saved = 0
        self.steps_seen = 0
        self.keyframes_input = self.DeclareAbstractInputPort("keyframes", AbstractValue.Make(Handle()))
        self.diagnostics_input = self.DeclareAbstractInputPort("planner_diagnostics",
                                                               AbstractValue.Make(Handle()))
        self.DeclarePeriodicPublishEvent(period, 0.0, self.Record)

    def set_callbacks(self, on_keyframes=None, on_steps=None, on_tick=None) -> None:
        """The callbacks (set once the mission knows where it writes)."""
        self._on_keyframes, self._on_steps, self._on_tick = on_keyframes, on_steps, on_tick

    def Record(self, context):
        t = context.get_time()
        log = self.keyframes_input.Eval(context)
        captured = log.version
        if log.obj is not None and captured > self.saved:
            if self._on_keyframes is not None:
                self._on_keyframes(log.obj.keyframes[self.saved:captured], t)
            self.saved = captured
        steps = self.diagnostics_input.Eval(context).version
        if steps > self.steps_seen:
            self.steps_seen = steps
            if self._on_steps is not None:
                self._on_steps(steps, t)
        if self._on_tick is not None:
            self._on_tick(captured, steps, t)
