"""NerfTrainer: trains the uncertainty NeRF online on the captured keyframes.

Input ``keyframes`` (Handle to the KeyframeLog).  Outputs ``nerf_field`` (a
:class:`~gainfield.plan.Handle` to the :class:`~gainfield.nerf.Nerf`, version = training
iterations) and ``training_stats`` (5: keyframes ingested, iterations, last loss, PSNR of
the last training batch in dB, skipped non-finite steps).

Schedule (deterministic, never wall time): every ``period`` simulated seconds, ingest the
keyframes captured since the last update and run ``iterations`` training steps (none
before the first keyframe).  A NaN or inf loss skips its step (the model is untouched)
and is counted.  The model is a member (Drake would deep-copy abstract state).
"""

from __future__ import annotations

import time

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from gainfield.nerf import Nerf
from gainfield.plan import Handle


class NerfTrainer(LeafSystem):
    def __init__(self, make_nerf, period: float = 1.0, iterations: int = 20):
        super().__init__()
        self._make_nerf = make_nerf
        self.nerf: Nerf = make_nerf()
        self._iterations = int(iterations)
        self.train_seconds = 0.0
        self.keyframes_input = self.DeclareAbstractInputPort("keyframes",
                                                             AbstractValue.Make(Handle()))
        nan = float("nan")
        self._stats_index = self.DeclareDiscreteState(BasicVector([0.0, 0.0, nan, nan, 0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self.Train)
        stats = {self.discrete_state_ticket(self._stats_index)}
        self.DeclareAbstractOutputPort("nerf_field", lambda: AbstractValue.Make(Handle()),
                                       self.CalcField, prerequisites_of_calc=stats)
        self.DeclareVectorOutputPort("training_stats", 5, self.CalcStats,
                                     prerequisites_of_calc=stats)

    def reset(self) -> None:
        self.nerf = self._make_nerf()
        self.train_seconds = 0.0

    def ingest(self, log) -> int:
        """Adds the keyframes of ``log`` the model has not got yet (those captured after the
        last scheduled update, e.g. the mission's last views, before the final training);
        returns how many."""
        new = log.since(len(self.nerf.keyframes))
        for kf in new:
            self.nerf.add_keyframe(kf)
        return len(new)

    def train_now(self, iterations: int, lr_end: float = 1.0, decay_fraction: float = 1.0) -> None:
        """Extra training outside the schedule (e.g. before the final evaluation; ``lr_end``
        and ``decay_fraction``: see :meth:`Nerf.train`)."""
        t = time.perf_counter()
        self.nerf.train(iterations, lr_end, decay_fraction)
        self.train_seconds += time.perf_counter() - t

    def Train(self, context, discrete_state):
        ingested = int(context.get_discrete_state(self._stats_index).get_value()[0])
        handle = self.keyframes_input.Eval(context)
        if handle.obj is not None:
            for kf in handle.obj.since(ingested, upto=handle.version):
                self.nerf.add_keyframe(kf)
            ingested = max(ingested, handle.version)
        if self.nerf.keyframes:
            self.train_now(self._iterations)
        n = self.nerf
        discrete_state.get_mutable_vector(self._stats_index).SetFromVector(
            [float(ingested), float(n.iteration), n.last_loss, n.last_psnr, float(n.skipped_steps)])

    def CalcField(self, context, output):
        iterations = int(context.get_discrete_state(self._stats_index).get_value()[1])
        output.set_value(Handle(self.nerf, iterations))  # Handle.get() checks nerf.version

    def CalcStats(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._stats_index).get_value())
