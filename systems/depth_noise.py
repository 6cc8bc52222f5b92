"""DepthNoise: adds depth-dependent Gaussian noise to a depth image (see gainfield.noise).

Input ``depth_image`` (ImageDepth32F), output ``noisy_depth_image`` (ImageDepth32F).  The
noise of a frame is a pure function of the seed and the simulated time, so a mission
repeats exactly and evaluating the port twice at one time gives the same image.
"""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F

from gainfield.noise import DepthNoiseModel, frame_rng


class DepthNoise(LeafSystem):
    def __init__(self, model: DepthNoiseModel, width: int, height: int, seed: int = 0):
        super().__init__()
        self._model = model
        self._seed = seed
        self.depth_input = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F(width, height)))
        self.DeclareAbstractOutputPort(
            "noisy_depth_image", lambda: AbstractValue.Make(ImageDepth32F(width, height)),
            self.CalcNoisyDepth, prerequisites_of_calc={self.depth_input.ticket()})

    def CalcNoisyDepth(self, context, output):
        image = self.depth_input.Eval(context)
        noisy = self._model.apply(image.data[:, :, 0], frame_rng(self._seed, context.get_time()))
        out = output.get_mutable_value()
        out.resize(image.width(), image.height())
        out.mutable_data[:, :, 0] = noisy
