"""TsdfMapper as a Drake system: fuses new keyframes once, versions its map."""

import math

import numpy as np

from gainfield.camera import CameraModel, view_pose
from gainfield.keyframe import Keyframe
from gainfield.plan import Handle, KeyframeLog
from gainfield.rendering import GroundTruthRenderer
from gainfield.tsdf import EMPTY, OCCUPIED, TsdfVolume
from gainfield.systems.tsdf_mapper import TsdfMapper


def test_mapper_fuses_each_keyframe_once_and_bumps_the_version(cabin):
    camera = CameraModel(100, 100, math.radians(67.38))
    r = GroundTruthRenderer(cabin, camera)
    lo, hi = cabin.flight_bounds()
    mapper = TsdfMapper(lambda: TsdfVolume(lo - [0, 0, 0.5], hi, 0.1, 0.5, 0.5, 6.0))
    ctx = mapper.CreateDefaultContext()
    log = KeyframeLog()
    mapper.keyframes_input.FixValue(ctx, Handle(log, 0))
    first = mapper.GetOutputPort("occupancy_map").Eval(ctx)
    assert first.version == 0
    X = view_pose([3.6, 0.0, 1.5], math.pi, 0.0)
    rgb, depth = r.render(X)
    log.append(Keyframe(rgb, depth, X, camera.K, 0.0, 0))
    mapper.keyframes_input.FixValue(ctx, Handle(log, 1))
    state = mapper.EvalUniquePeriodicDiscreteUpdate(ctx)
    ctx.SetDiscreteState(state)
    handle = mapper.GetOutputPort("occupancy_map").Eval(ctx)
    assert handle.version == 1 and handle.obj is mapper.volume
    stats = mapper.GetOutputPort("mapping_stats").Eval(ctx)
    assert list(stats) == [1.0] and len(mapper.integration_ms) == 1
    vol = handle.obj
    assert vol.state_at([2.5, 0.0, 1.5])[0] == EMPTY
    assert vol.state_at([1.4, 0.0, 1.2])[0] == OCCUPIED  # the cabin's +x wall
    # Firing again without new keyframes fuses nothing.
    ctx.SetDiscreteState(mapper.EvalUniquePeriodicDiscreteUpdate(ctx))
    assert mapper.GetOutputPort("occupancy_map").Eval(ctx).version == 1
    assert len(mapper.integration_ms) == 1
    mapper.reset()
    assert mapper.volume.version == 0 and not mapper.integration_ms
