"""Meshcat helpers: a server on localhost and the self-contained HTML replay."""

from __future__ import annotations

from pathlib import Path

from pydrake.geometry import Meshcat, MeshcatParams


def make_meshcat(live: bool = False, port: int | None = None) -> Meshcat:
    """A Meshcat server on localhost.  Port 0 (an ephemeral port) unless ``live`` asks for
    the usual 7000-7099 range, where a browser is expected; the URL is printed then."""
    params = MeshcatParams(host="localhost", port=port if port is not None else (None if live else 0))
    if live:
        meshcat = Meshcat(params)
    else:  # only for the replay: Drake's "Meshcat listening ..." line would mislead
        import logging

        drake_log = logging.getLogger("drake")  # pydrake forwards its log to Python's
        previous = drake_log.level
        drake_log.setLevel(logging.WARNING)
        try:
            meshcat = Meshcat(params)
        finally:
            drake_log.setLevel(previous)
    if live:
        print(f"Meshcat is live at {meshcat.web_url()}")
    return meshcat


def write_replay(meshcat: Meshcat, path: Path) -> Path:
    """Stops the recording, publishes it and writes one self-contained HTML file."""
    meshcat.StopRecording()
    meshcat.PublishRecording()
    path = Path(path)
    path.write_text(meshcat.StaticHtml())
    return path


def frame_scene(meshcat: Meshcat, scene) -> None:
    """Points Meshcat's camera at the scene from above one corner of the flight volume."""
    import numpy as np

    center = np.array(scene.config.scene_center, float)
    lo, hi = scene.flight_bounds()
    r = 0.5 * float(np.max(hi[:2] - lo[:2]))
    if scene.config.kind == "indoor":
        eye = center + np.array([0.0, -0.2 * r, 0.4 * (hi[2] - center[2])])
        meshcat.SetCameraPose(eye, center + np.array([0.0, 0.5 * r, -0.3]))
        return
    meshcat.SetCameraPose(center + np.array([1.1 * r, -1.1 * r, 0.9 * r]), center)
