"""Re-score a stored mission with the current evaluation protocol.

    gainfield evaluate runs/cabin-v6-seed0            # writes runs/cabin-v6-seed0/evaluation.json

A mission folder holds everything its reconstruction needs: the scenario (in
``metrics.json``), the keyframes and the trained NeRF (``nerf/``).  The coarse TSDF that
guides the NeRF's samples at query time is rebuilt from the keyframes in capture order,
which gives the map the mission ended with.  Nothing is trained: the figures are those of
the stored model.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path


class EvaluateError(ValueError):
    """A folder that does not hold a finished mission (the message says what is missing)."""


def _known_fields(schema, data: dict, prefix: str = "") -> tuple[dict, list[str]]:
    """The part of ``data`` that ``schema`` (a dataclass) has fields for, and the dotted
    names of the rest (fields of older versions, e.g. a retired evaluation option)."""
    fields = {f.name: f for f in dataclasses.fields(schema)}
    kept, dropped = {}, []
    for key, value in data.items():
        if key not in fields:
            dropped.append(prefix + key)
            continue
        sub = fields[key].type
        if isinstance(value, dict) and dataclasses.is_dataclass(sub):
            value, more = _known_fields(sub, value, prefix + key + ".")
            dropped += more
        kept[key] = value
    return kept, dropped


def _scenario_of(schema, data: dict):
    import yaml
    from pydrake.common.yaml import yaml_load_typed

    from gainfield.config_io import _apply_aliases

    kept, dropped = _known_fields(schema, _apply_aliases(schema, dict(data), "metrics.json"))
    return yaml_load_typed(schema=schema, data=yaml.safe_dump(kept), defaults=schema()), dropped


def load_run(run: str | Path, test_views: int | None = None, mesh_method: str | None = None):
    """A stored mission's (scenario, scene, keyframes, NeRF, coarse TSDF rebuilt from the
    keyframes, stored metrics); an :class:`EvaluateError` says what is missing."""
    from gainfield.tsdf import make_volume_factory
    from gainfield.diagrams.scenario import Scenario
    from gainfield.keyframe import load_keyframes
    from gainfield.nerf import Nerf, field_box
    from gainfield.scene import load_scene

    run = Path(run)
    metrics = run / "metrics.json"
    if not metrics.is_file():
        raise EvaluateError(f"{run}: no metrics.json (not a mission folder)")
    stored_record = json.loads(metrics.read_text())
    uses_model = stored_record.get("reconstruction", "nerf") == "nerf"
    if uses_model and not (run / "nerf" / "nerf.pt").is_file():
        raise EvaluateError(f"{run}: no nerf/nerf.pt (the mission stopped before it trained a model)")
    if not (run / "keyframes").is_dir():
        raise EvaluateError(f"{run}: no keyframes/ folder")
    stored = json.loads(metrics.read_text())
    s, dropped = _scenario_of(Scenario, stored.get("scenario") or {})
    stored["_dropped_fields"] = dropped
    if test_views is not None:
        s.evaluation.test_views = test_views
    if mesh_method is not None:
        s.evaluation.mesh_method = mesh_method
    scene = load_scene(s.scene, overrides=s.scene_overrides or None, up_axis=s.up_axis or None)
    keyframes = load_keyframes(run / "keyframes")
    if not keyframes:
        raise EvaluateError(f"{run}/keyframes: no keyframes")
    nerf = None   # a method without a model (AEP, IPP): its reconstruction is the fine TSDF
    if uses_model:
        nerf = Nerf.load(run / "nerf", *field_box(scene))
        if not nerf.keyframes:  # a mission stores them once, in keyframes/: train on them too
            for kf in keyframes:
                nerf.add_keyframe(kf)
    volume = make_volume_factory(scene)()
    for kf in keyframes:
        volume.integrate(kf.depth, kf.camera(), kf.X_WC)
    return s, scene, keyframes, nerf, volume, stored


def rescore(run: str | Path, out: str | Path | None = None, test_views: int | None = None,
            fine_tsdf: bool = True, mesh_method: str | None = None, split: str = "test") -> dict:
    """Scores a stored mission with the current protocol on the scene's ``split`` (the
    test views, or the validation views that every comparison made to choose a default
    must use) and writes ``evaluation.json`` (``evaluation_validation.json`` for the
    validation split) into ``out`` (default: the run's folder); ``test_views`` is the
    size of an evenly spread subset of the split's views (default: the scenario's)."""
    from gainfield.evaluation import Evaluation, evaluate_reconstruction, evenly_spaced

    run = Path(run)
    s, scene, keyframes, nerf, volume, stored = load_run(run, test_views, mesh_method)
    dropped = stored.pop("_dropped_fields")
    camera = keyframes[0].camera()
    t = time.perf_counter()
    ev = Evaluation(scene, camera, points=s.evaluation.points, subset=s.evaluation.test_views,
                    split=split)
    ground_truth_s = time.perf_counter() - t
    subset_ids = ([ev.view_ids[k] for k in evenly_spaced(len(ev.view_ids), s.evaluation.per_step_views)]
                  if s.evaluation.per_step_views and not s.evaluation.test_views and split == "test"
                  else ())
    out_dir = Path(out) if out else run
    record = evaluate_reconstruction(ev, nerf, volume, keyframes, s.evaluation.mesh_method,
                                     s.evaluation.mesh_resolution or scene.config.planning.l_res / 5.0,
                                     out=None, subset_ids=subset_ids, fine_tsdf=fine_tsdf)
    record["wall_s"]["ground_truth_s"] = ground_truth_s
    record["run"] = str(run)
    record["stored_status"] = stored.get("status")
    record["scenario_fields_ignored"] = dropped
    record["protocol"] = {"split": split, "views": len(ev.views), "points": s.evaluation.points,
                          "scenario": dataclasses.asdict(s.evaluation)}
    if split == "test":
        record["protocol"]["test_views"] = len(ev.views)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = "evaluation.json" if split == "test" else f"evaluation_{split}.json"
    (out_dir / name).write_text(json.dumps(record, indent=2, default=float))
    return record
