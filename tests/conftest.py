"""Shared fixtures: small scenes written on the fly, in every supported format."""

import os

# Before anything can import torch (and with it MKL): strict conditional numerical
# reproducibility, so the determinism tests compare floats exactly whatever the import order.
os.environ.setdefault("MKL_CBWR", "AUTO,STRICT")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("GAINFIELD_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


_TORCH_THREADS = torch.get_num_threads()


@pytest.fixture(autouse=True)
def _torch_threads():
    """A mission sets torch's thread count (its scenario's torch_threads): put back the
    session's count after every test, so none leaks into the next."""
    yield
    torch.set_num_threads(_TORCH_THREADS)


def asymmetric_mesh() -> trimesh.Trimesh:
    """A box 1 x 2 x 0.5 m centred at (0.5, 1.0, 0.25) plus a small cube on top: its
    orientation is visible from any axis, so a wrong y-up/z-up turn would show."""
    a = trimesh.creation.box(extents=(1.0, 2.0, 0.5))
    a.apply_translation((0.5, 1.0, 0.25))
    b = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
    b.apply_translation((0.2, 1.7, 0.65))
    return trimesh.util.concatenate([a, b])


@pytest.fixture(scope="session")
def mesh_files(tmp_path_factory) -> dict:
    """The asymmetric mesh in every supported mesh format (world frame z up)."""
    root = tmp_path_factory.mktemp("formats")
    mesh = asymmetric_mesh()
    files = {}
    for ext in ("obj", "ply", "stl"):
        path = root / f"thing.{ext}"
        mesh.export(str(path))
        files[ext] = path
    # OBJ without normals.
    bare = root / "bare.obj"
    lines = [f"v {x} {y} {z}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    bare.write_text("\n".join(lines) + "\n")
    files["obj_no_normals"] = bare
    # glTF / GLB are y-up: store the mesh rotated so that after Drake's y-up -> z-up turn
    # it is the same object in the same place.
    R_inv = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    y_up = mesh.copy()
    y_up.vertices = y_up.vertices @ R_inv.T
    glb = root / "thing.glb"
    glb.write_bytes(trimesh.exchange.gltf.export_glb(trimesh.Scene(y_up)))
    files["glb"] = glb
    gltf_files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(y_up), merge_buffers=True)
    gdir = root / "gltf"
    gdir.mkdir()
    for name, data in gltf_files.items():
        (gdir / name).write_bytes(data)
    files["gltf"] = gdir / "model.gltf"
    # SDF with the same geometry as box primitives.
    sdf = root / "thing.sdf"
    sdf.write_text("""<?xml version="1.0"?>
<sdf version="1.7"><model name="thing"><static>true</static><link name="base">
 <visual name="big"><pose>0.5 1.0 0.25 0 0 0</pose><geometry><box><size>1 2 0.5</size></box></geometry>
  <material><diffuse>0.8 0.3 0.2 1</diffuse></material></visual>
 <visual name="small"><pose>0.2 1.7 0.65 0 0 0</pose><geometry><box><size>0.3 0.3 0.3</size></box></geometry></visual>
</link></model></sdf>
""")
    files["sdf"] = sdf
    urdf = root / "thing.urdf"
    urdf.write_text("""<?xml version="1.0"?>
<robot name="thing"><link name="world_link">
 <visual><origin xyz="0.5 1.0 0.25"/><geometry><box size="1 2 0.5"/></geometry></visual>
 <visual><origin xyz="0.2 1.7 0.65"/><geometry><box size="0.3 0.3 0.3"/></geometry></visual>
</link></robot>
""")
    files["urdf"] = urdf
    return files


@pytest.fixture(scope="session")
def cabin():
    from gainfield.scene import load_scene

    return load_scene("cabin")
