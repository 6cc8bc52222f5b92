"""TsdfMapper: fuses captured keyframes into the coarse TSDF and serves the occupancy map.

Input ``keyframes`` (Handle to the KeyframeLog).  Outputs ``occupancy_map`` (a
:class:`~gainfield.plan.Handle` to the :class:`~gainfield.tsdf.TsdfVolume`, whose
``version`` counts the frames fused, so the planner knows when it changed) and
``mapping_stats`` (1: frames fused).  Wall-clock timing stays out of the Context
(``integration_ms``, a member, keeps the time of every integration).

A periodic update fuses the keyframes not fused yet.  The volume is a member (Drake
would deep-copy abstract state); ``reset`` empties it.  ``integration_ms`` keeps the
wall time of every integration.
"""

from __future__ import annotations

import time

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from gainfield.plan import Handle
from gainfield.tsdf import TsdfVolume


class TsdfMapper(LeafSystem):
    def __init__(self, make_volume, period: float = 0.1):
        """``make_volume`` returns a fresh, empty TsdfVolume (called now and on reset)."""
        super().__init__()
        self._make_volume = make_volume
        self.volume: TsdfVolume = make_volume()
        self.integration_ms: list[float] = []
        self.keyframes_input = self.DeclareAbstractInputPort("keyframes",
                                                             AbstractValue.Make(Handle()))
        self._fused_index = self.DeclareDiscreteState(BasicVector([0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self.UpdateMap)
        fused = {self.discrete_state_ticket(self._fused_index)}
        self.DeclareAbstractOutputPort("occupancy_map", lambda: AbstractValue.Make(Handle()),
                                       self.CalcMap, prerequisites_of_calc=fused)
        self.DeclareVectorOutputPort("mapping_stats", 1, self.CalcStats,
                                     prerequisites_of_calc=fused)

    def reset(self) -> None:
        self.volume = self._make_volume()
        self.integration_ms.clear()

    def UpdateMap(self, context, discrete_state):
        fused = context.get_discrete_state(self._fused_index).get_value()[0]
        handle = self.keyframes_input.Eval(context)
        log = handle.obj
        if log is None or handle.version <= fused:
            return
        for kf in log.since(int(fused), upto=handle.version):
            t = time.perf_counter()
            self.volume.integrate(kf.depth, kf.camera(), kf.X_WC)
            self.integration_ms.append(1000.0 * (time.perf_counter() - t))
        discrete_state.get_mutable_vector(self._fused_index).SetFromVector([float(handle.version)])

    def fuse(self, log) -> int:
        """Fuses the keyframes of ``log`` not fused yet (outside the schedule: the mission's
        last views, before the final evaluation); returns how many."""
        new = log.since(self.volume.version)
        for kf in new:
            t = time.perf_counter()
            self.volume.integrate(kf.depth, kf.camera(), kf.X_WC)
            self.integration_ms.append(1000.0 * (time.perf_counter() - t))
        return len(new)

    def CalcMap(self, context, output):
        fused = int(context.get_discrete_state(self._fused_index).get_value()[0])
        output.set_value(Handle(self.volume, fused))  # Handle.get() checks volume.version

    def CalcStats(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._fused_index).get_value())
