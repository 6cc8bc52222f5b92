"""The demo flight in closed loop, as the README's first command runs it (smaller)."""

import json
import subprocess
import sys

import numpy as np
from PIL import Image

from gainfield.diagrams.demo import run_demo
from gainfield.keyframe import load_keyframes


def test_demo_flight_captures_every_view_and_writes_replay(tmp_path, cabin):
    summary = run_demo("cabin", tmp_path, views=3, image_scale=0.25, progress=False)
    assert summary["views_captured"] == 3 and summary["views_missed"] == 0
    frames = load_keyframes(tmp_path / "keyframes")
    assert [f.index for f in frames] == [0, 1, 2]
    for f in frames:
        assert f.rgb.shape == (100, 100, 3) and f.rgb.std() > 10
        valid = np.isfinite(f.depth) & (f.depth > 0)
        assert valid.mean() > 0.5
        # The keyframe pose is the pose the camera really had: its depth agrees with the
        # ground-truth surface (noise is millimetres).
        from gainfield.camera import backproject

        pts = backproject(f.depth, f.camera(), f.X_WC, stride=4)
        assert np.median(cabin.distance_to_surface(pts)) < 0.02
    png = Image.open(tmp_path / "keyframes" / "rgb_0000.png")
    assert png.size == (100, 100)
    html = (tmp_path / "replay.html").read_text()
    assert "<html" in html.lower() and len(html) > 100_000
    assert "http://localhost" not in html, "the replay must be self-contained"
    traj = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    assert traj.shape[1] == 4 and len(traj) > 10
    # The flown trace keeps clear of the cabin.
    assert np.min(cabin.distance_to_surface(traj[:, 1:])) > 0.5
    assert json.loads((tmp_path / "summary.json").read_text())["views_captured"] == 3


def test_cli_reports_bad_scene_clearly(tmp_path):
    out = subprocess.run([sys.executable, "-m", "gainfield.diagrams.cli", "scene-info",
                          str(tmp_path / "missing.glb")], capture_output=True, text=True)
    assert out.returncode == 2
    assert "missing.glb: no such file" in out.stderr


def test_cli_scene_info_of_shipped_scene():
    out = subprocess.run([sys.executable, "-m", "gainfield.diagrams.cli", "scene-info", "cabin"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    assert info["name"] == "cabin" and info["triangles"] > 100
