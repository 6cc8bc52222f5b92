"""Meshcat helpers: a server on localhost and the self-contained HTML replay."""

from __future__ import annotations

from pathlib import Path

from pydrake.geometry import Meshcat, MeshcatParams


def make_meshcat(live: bool = False, port: int | None = None) -> Meshcat:
    """A Meshcat server on localhost.  Port 0 (an ephemeral port) unless ``live`` asks for
    the usual 7000-7099 range, where a browser is expected; the URL is printed then."""
    params = MeshcatParams(host="localhost", port=port if port is not None else (None if live else 0))
    meshcat = Meshcat(params)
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
