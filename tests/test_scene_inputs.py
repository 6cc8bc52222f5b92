"""Scene inputs that used to fail late or silently (issue 12, reliability items 4, 6, 8):
each is refused at load time with an error that names the file and the problem, or
loads with a warning that says what it did."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest
import trimesh

from gainfield.scene import SceneError, SceneWarning, check_map_memory, load_scene


def _box_obj(path, extents=(1.0, 1.0, 1.0), offset=(0.0, 0.0, 0.5), header=b""):
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(offset)
    text = "".join(f"v {x} {y} {z}\n" for x, y, z in box.vertices)
    text += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in box.faces)
    path.write_bytes(header + text.encode())
    return path


def test_a_start_inside_the_cabin_is_refused_naming_the_overrides(tmp_path):
    """Reliability 4: start (0, 0, 1.2) lies inside the cabin (its walls are open sheets,
    0.92 m away, so the clearance check alone passed it and a mission flew inside)."""
    ov = tmp_path / "inside_cabin.yaml"
    ov.write_text("start: {position: [0.0, 0.0, 1.2]}\n")
    with pytest.raises(SceneError, match=r"inside_cabin.yaml.*start position \[0.0, 0.0, 1.2\] is "
                                         r"enclosed by the geometry"):
        load_scene("cabin", overrides=ov)
    for name in ("cabin", "childroom", "alexander"):  # the shipped starts stay valid
        load_scene(name)


def test_the_mission_cli_refuses_a_start_inside_an_object_and_writes_nothing(tmp_path):
    ov = tmp_path / "inside_cabin.yaml"
    ov.write_text("start: {position: [0.0, 0.0, 1.2]}\n")
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "gainfield.diagrams.cli", "mission", "--quick",
                        "--scene-overrides", str(ov), "--out", str(out), "--no-progress"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert "gainfield: error:" in r.stderr and "enclosed by the geometry" in r.stderr
    assert not out.exists()


def test_a_millimetre_mesh_is_refused_with_the_memory_figure_and_the_knob(tmp_path):
    """Reliability 6: a 1 mm mesh loaded, then the mission tried to allocate TiB."""
    tiny = _box_obj(tmp_path / "tiny.obj", extents=(0.001, 0.001, 0.001), offset=(0, 0, 0.0005))
    with pytest.raises(SceneError, match=r"tiny.obj: the coarse map would need .* GiB .* raise "
                                         r"planning.l_res"):
        check_map_memory(load_scene(tiny))  # loading alone is fine: rendering needs no map
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "gainfield.diagrams.cli", "mission", "--quick",
                        "--scene", str(tiny), "--out", str(out), "--no-progress"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "the coarse map would need" in r.stderr, r.stderr
    assert not out.exists()


def test_degenerate_and_non_finite_meshes_name_the_problem(tmp_path):
    flat = tmp_path / "flat.obj"
    flat.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n")
    with pytest.raises(SceneError, match=r"flat.obj: all 2 faces have zero area"):
        load_scene(flat)
    bad = tmp_path / "nan.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 nan\nv 0 0 inf\nf 1 2 3\nf 1 2 4\n")
    with pytest.raises(SceneError, match=r"nan.obj: 2 vertices have NaN or infinite coordinates "
                                         r"\(0-based vertex indices 2, 3\)"):
        load_scene(bad)


def test_an_obj_with_a_latin1_comment_loads(tmp_path):
    """It failed with "No module named 'charset_normalizer'" (trimesh's decoder of
    non-UTF-8 text, now a dependency); a missing reader is no longer called a bad file."""
    obj = _box_obj(tmp_path / "latin.obj", header="# mod\xe8le cr\xe9\xe9 \xe0 Montr\xe9al\n".encode("latin-1"))
    scene = load_scene(obj)
    assert len(scene.ground_truth_mesh().faces) == 12


def test_an_obj_whose_material_library_is_missing_warns(tmp_path):
    obj = _box_obj(tmp_path / "nomtl.obj", header=b"mtllib gone.mtl\n")
    with pytest.warns(SceneWarning, match=r"nomtl.obj: its material library 'gone.mtl' is missing"):
        scene = load_scene(obj)
    assert scene.parts[0].rgba == tuple(scene.config.geometry_color)


def test_validation_errors_of_an_override_name_the_overrides_file(tmp_path):
    ov = tmp_path / "my_overrides.yaml"
    ov.write_text("flight_volume: {min: [0, 0, 0], max: [-1, 1, 1]}\n")
    with pytest.raises(SceneError, match=r"cabin.yaml \(with overrides .*my_overrides.yaml\): "
                                         r"flight_volume.max"):
        load_scene("cabin", overrides=ov)


def _y_up_slab(tmp_path):
    """A 10 x 8 m slab 2 m tall, authored y-up: its height along y, its base at y = 0."""
    return _box_obj(tmp_path / "city.obj", extents=(10.0, 2.0, 8.0), offset=(0.0, 1.0, 0.0))


def test_a_y_up_mesh_warns_and_up_axis_y_stands_it_upright(tmp_path):
    """Reliability 8: a y-up OBJ loaded on its side with nothing said."""
    obj = _y_up_slab(tmp_path)
    with pytest.warns(SceneWarning, match=r"city.obj: the mesh looks y-up"):
        sideways = load_scene(obj)
    assert np.allclose(np.ptp(sideways.ground_truth_mesh().vertices, axis=0), [10, 2, 8])
    with warnings.catch_warnings():
        warnings.simplefilter("error", SceneWarning)  # upright: no warning
        upright = load_scene(obj, up_axis="y")
    lo, hi = upright.ground_truth_mesh().bounds
    assert np.allclose(hi - lo, [10, 8, 2]) and abs(lo[2]) < 1e-9   # standing on z = 0
    assert np.allclose(upright.parts[0].X_WG[:3, :3] @ [0, 1, 0], [0, 0, 1])  # render turned alike
    # The bare mesh's derived description follows the turned mesh (flown above it).
    assert upright.config.flight_volume.max[2] > 2.0 and upright.config.up_axis == "y"
    ov = tmp_path / "ov.yaml"
    ov.write_text("up_axis: y\n")
    assert np.allclose(np.ptp(load_scene(obj, overrides=ov).ground_truth_mesh().vertices, axis=0),
                       [10, 8, 2])
    bad = tmp_path / "bad.yaml"
    bad.write_text("up_axis: x\n")
    with pytest.raises(SceneError, match=r"bad.yaml: up_axis must be 'z' or 'y', got 'x'"):
        load_scene(obj, overrides=bad)


def test_the_y_up_scene_renders_where_its_ground_truth_is(tmp_path):
    from gainfield.camera import look_at, view_pose
    from gainfield.rendering import GroundTruthRenderer

    scene = load_scene(_y_up_slab(tmp_path), up_axis="y")
    renderer = GroundTruthRenderer(scene, scene.camera_model().scaled(0.25))
    p = np.array([0.0, -9.0, 6.0])
    _, depth = renderer.render(view_pose(p, *look_at(p, np.array([0.0, 0.0, 1.0]))))
    hit = np.isfinite(depth) & (depth < 30)
    assert hit.mean() > 0.2   # the slab is in view, where the ground truth says it is


def test_up_axis_from_the_command_line(tmp_path, capsys):
    """`gainfield scene-info MESH --up-axis y` loads the y-up mesh upright (and a bad
    axis is an argument error, rc 2); `mission --up-axis` reaches the scenario."""
    import json

    from gainfield.diagrams.cli import main

    obj = _y_up_slab(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        assert main(["scene-info", str(obj), "--up-axis", "y"]) == 0
    info = json.loads(capsys.readouterr().out)
    lo, hi = np.array(info["bounds"])
    assert np.allclose(hi - lo, [10, 8, 2]) and info["config"]["up_axis"] == "y"
    with pytest.raises(SystemExit) as e:
        main(["mission", "--up-axis", "x"])
    assert e.value.code == 2
