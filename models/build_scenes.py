"""Regenerates the shipped scenes' meshes and textures (``models/scenes/<name>/``).

Usage: ``python -m gainfield.models.build_scenes [cabin childroom alexander]``.

The output is committed; this script exists so that the scenes are reproducible and can
be changed.  Every random texture comes from a generator seeded by the scene's name, so
running it twice writes identical files.  The YAML files beside the meshes are written
by hand and are not touched here.
"""

from __future__ import annotations

import sys
import zlib
from pathlib import Path

import numpy as np

from gainfield.models import procedural as P

SCENES_DIR = Path(__file__).resolve().parent / "scenes"


def _rng(name: str) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(name.encode()))


def build_cabin() -> P.MeshBuilder:
    """A log cabin of about 3.2 x 2.6 x 3 m on a 10 x 10 m textured ground.

    The whole scene (ground excluded) fits in about 3.6 x 3.4 x 3.0 m so that the paper's
    held-out views on a 3 m hemisphere around the centre stay clear of every surface.
    """
    rng = _rng("cabin")
    b = P.MeshBuilder()
    ground = b.add_material(P.Material("ground", P.texture_ground(rng), tile=2.0))
    logs = b.add_material(P.Material("logs", P.texture_planks(rng, base=(0.58, 0.4, 0.24)), 1.2))
    roof = b.add_material(P.Material("shingles", P.texture_shingles(rng), tile=1.0))
    stone = b.add_material(P.Material("stone", P.texture_stone(rng), tile=1.0))
    brick = b.add_material(P.Material("brick", P.texture_bricks(rng), tile=0.5))
    glass = b.add_material(P.Material("window", P.texture_glass(rng), tile=0.6))
    door = b.add_material(P.Material("door", P.texture_planks(rng, base=(0.35, 0.2, 0.12),
                                                              planks=5), tile=0.9))
    deck = b.add_material(P.Material("deck", P.texture_planks(rng, base=(0.62, 0.52, 0.38),
                                                              planks=8), tile=1.0))
    gable = b.add_material(P.Material("gable", P.texture_painted(rng, base=(0.85, 0.8, 0.62)),
                                      tile=1.0))

    b.add_quad(ground, [[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]])
    x0, x1, y0, y1, h = -1.4, 1.4, -1.1, 1.1, 1.8
    # Stone foundation, log walls, gable roof with its ridge along x.
    b.add_box(stone, [x0 - 0.05, y0 - 0.05, 0.0], [x1 + 0.05, y1 + 0.05, 0.3], faces="+x -x +y -y")
    b.add_box(logs, [x0, y0, 0.3], [x1, y1, h], faces="+x -x +y -y")
    b.add_gable_roof(roof, gable, x0, x1, y0, y1, h, 2.7, overhang=0.2)
    # Chimney through the back slope.
    b.add_box(brick, [0.55, 0.25, 1.9], [0.85, 0.55, 3.0])
    # Door and windows on the front (-y) wall, windows on the sides and the back.
    b.add_box(door, [-0.35, y0 - 0.04, 0.3], [0.35, y0, 1.55], faces="-y +x -x +z")
    for cx in (-0.95, 0.95):
        b.add_box(glass, [cx - 0.3, y0 - 0.03, 0.8], [cx + 0.3, y0, 1.4], faces="-y +x -x +z -z")
        b.add_box(glass, [cx - 0.3, y1, 0.8], [cx + 0.3, y1 + 0.03, 1.4], faces="+y +x -x +z -z")
    for sx in (x0, x1):
        out = -1 if sx == x0 else 1
        lo = [sx if out > 0 else sx - 0.03, -0.35, 0.8]
        hi = [sx + 0.03 if out > 0 else sx, 0.35, 1.4]
        b.add_box(glass, lo, hi, faces=("+x" if out > 0 else "-x") + " +y -y +z -z")
    # A plank deck with two steps in front of the door, and a bench.
    b.add_box(deck, [-1.0, -1.65, 0.0], [1.0, y0, 0.25], faces="+x -x -y +z")
    b.add_box(deck, [-0.45, -1.85, 0.0], [0.45, -1.65, 0.12], faces="+x -x -y +z")
    b.add_box(door, [-1.35, -1.0, 0.0], [-1.1, -0.95, 0.0 + 0.45], faces="+x -x -y +y +z")
    # A woodpile against the right wall: stacked logs (cylinders lying along y are
    # approximated by small boxes, which keeps the triangle count low).
    for i in range(3):
        for j in range(4 - i):
            z = 0.3 + 0.16 * i
            y = -0.5 + 0.17 * j + 0.085 * i
            b.add_box(logs, [x1 + 0.03, y, z - 0.15], [x1 + 0.33, y + 0.15, z], faces="+x +y -y +z")
    return b


def build_childroom() -> P.MeshBuilder:
    """A 6 x 6 x 3 m child's room with a bed, a table and chairs, shelves and toys."""
    rng = _rng("childroom")
    b = P.MeshBuilder()
    floor = b.add_material(P.Material("floor", P.texture_planks(rng, base=(0.7, 0.52, 0.32),
                                                                planks=8), tile=1.6))
    wall = b.add_material(P.Material("wall", P.texture_painted(rng, base=(0.93, 0.86, 0.7)), 2.0))
    wallpaper = b.add_material(P.Material("wallpaper", P.texture_dots(rng, base=(0.55, 0.75, 0.9),
                                                                      dot=(1.0, 1.0, 1.0), n=8),
                                          tile=1.0))
    ceiling = b.add_material(P.Material("ceiling", P.texture_painted(rng, base=(0.95, 0.95, 0.95),
                                                                     amount=0.08), tile=2.0))
    wood = b.add_material(P.Material("wood", P.texture_planks(rng, base=(0.85, 0.7, 0.5),
                                                              planks=4), tile=0.8))
    blanket = b.add_material(P.Material("blanket", P.texture_fabric(rng), tile=0.6))
    rug = b.add_material(P.Material("rug", P.texture_tiles(rng, colors=((0.9, 0.4, 0.3),
                                                                        (0.3, 0.6, 0.4)), n=4,
                                                           grout=0.0), tile=1.2))
    toy = b.add_material(P.Material("toy", P.texture_dots(rng), tile=0.3))
    toy2 = b.add_material(P.Material("toy2", P.texture_tiles(rng, colors=((0.95, 0.85, 0.1),
                                                                          (0.85, 0.1, 0.1)), n=3),
                                     tile=0.3))
    glass = b.add_material(P.Material("window", P.texture_glass(rng), tile=1.2))
    door = b.add_material(P.Material("door", P.texture_planks(rng, base=(0.4, 0.28, 0.2),
                                                              planks=5), tile=1.0))

    L, H = 3.0, 3.0
    b.add_inward_box(wall, [-L, -L, 0], [L, L, H], faces="+x -x -y",
                     mats={"-y": wallpaper})
    b.add_inward_box(wallpaper, [-L, -L, 0], [L, L, H], faces="+y")
    b.add_inward_box(floor, [-L, -L, 0], [L, L, H], faces="-z")
    b.add_inward_box(ceiling, [-L, -L, 0], [L, L, H], faces="+z")
    # Window on +x wall, door on -x wall (thin boxes just in front of the wall).
    b.add_box(glass, [L - 0.03, -0.8, 1.0], [L, 0.8, 2.2], faces="-x +y -y +z -z")
    b.add_box(door, [-L, 0.6, 0.0], [-L + 0.04, 1.5, 2.1], faces="+x +y -y +z")
    # Bed in the (-x, +y) corner: frame, mattress with blanket, pillow, headboard.
    b.add_box(wood, [-2.95, 0.9, 0.0], [-1.55, 2.95, 0.3], faces="+x -y +z")
    b.add_box(blanket, [-2.9, 0.95, 0.3], [-1.6, 2.6, 0.5], faces="+x -x -y +z")
    b.add_box(wallpaper, [-2.7, 2.6, 0.3], [-1.8, 2.9, 0.55])
    b.add_box(wood, [-2.95, 2.9, 0.0], [-1.55, 2.97, 1.0], faces="-y +x -x +z")
    # Table with four legs and two chairs near the centre-left.
    tx, ty = 0.6, -1.2
    b.add_box(wood, [tx - 0.6, ty - 0.4, 0.7], [tx + 0.6, ty + 0.4, 0.76])
    for sx in (-0.55, 0.52):
        for sy in (-0.35, 0.32):
            b.add_box(wood, [tx + sx, ty + sy, 0.0], [tx + sx + 0.05, ty + sy + 0.05, 0.7],
                      faces="+x -x +y -y")
    for cx, side in ((tx - 0.25, -1), (tx + 0.25, 1)):
        cy = ty + side * 0.65
        b.add_box(toy2, [cx - 0.2, cy - 0.2, 0.4], [cx + 0.2, cy + 0.2, 0.45])
        for sx in (-0.2, 0.16):
            for sy in (-0.2, 0.16):
                b.add_box(wood, [cx + sx, cy + sy, 0.0], [cx + sx + 0.04, cy + sy + 0.04, 0.4],
                          faces="+x -x +y -y")
        by = cy + side * 0.18
        b.add_box(wood, [cx - 0.2, min(by, by + side * 0.04), 0.45],
                  [cx + 0.2, max(by, by + side * 0.04), 0.9])
    # Shelves against the +y wall: two sides, four boards, toys on them.
    sx0, sx1 = 0.2, 1.8
    for x in (sx0, sx1 - 0.04):
        b.add_box(wood, [x, 2.6, 0.0], [x + 0.04, 2.98, 1.8], faces="+x -x -y +z")
    for k, z in enumerate((0.05, 0.6, 1.15, 1.7)):
        b.add_box(wood, [sx0, 2.6, z], [sx1, 2.98, z + 0.04], faces="-y +z -z")
        if k < 3:
            for i in range(3):
                x = sx0 + 0.15 + 0.45 * i
                mat = toy if (i + k) % 2 == 0 else toy2
                b.add_box(mat, [x, 2.68, z + 0.04], [x + 0.25, 2.9, z + 0.04 + 0.2 + 0.05 * i])
    # Rug, toy blocks and a ball on the floor.
    b.add_box(rug, [-1.2, -0.8, 0.0], [1.4, 1.2, 0.01], faces="+z +x -x +y -y")
    for i, (x, y, s) in enumerate(((-0.6, 0.3, 0.25), (-0.3, 0.5, 0.2), (-0.45, 0.4, 0.15))):
        z = 0.01 if i < 2 else 0.26
        b.add_box(toy if i % 2 else toy2, [x, y, z], [x + s, y + s, z + s])
    b.add_sphere(toy, [0.9, 0.7, 0.21], 0.2)
    # A toy chest by the window wall.
    b.add_box(toy2, [2.3, -2.6, 0.0], [2.95, -1.7, 0.55])
    return b


def build_alexander() -> P.MeshBuilder:
    """A large stone building of about 48 x 38 x 30 m: a main hall, four corner towers
    with conical roofs, a central dome on a drum and a portico, on a 120 x 120 m ground."""
    rng = _rng("alexander")
    b = P.MeshBuilder()
    ground = b.add_material(P.Material("ground", P.texture_ground(rng), tile=8.0))
    stone = b.add_material(P.Material("stone", P.texture_stone(rng), tile=4.0))
    facade = b.add_material(P.Material("facade", P.texture_bricks(rng, brick=(0.72, 0.62, 0.5),
                                                                  mortar=(0.55, 0.5, 0.45),
                                                                  rows=6, cols=3), tile=3.0))
    roof = b.add_material(P.Material("roof", P.texture_shingles(rng, base=(0.25, 0.35, 0.42)),
                                     tile=3.0))
    copper = b.add_material(P.Material("copper", P.texture_tiles(rng, colors=((0.35, 0.6, 0.5),
                                                                              (0.3, 0.52, 0.45)),
                                                                 n=8), tile=3.0))
    glass = b.add_material(P.Material("window", P.texture_glass(rng, panes=3), tile=3.0))
    gable = b.add_material(P.Material("gable", P.texture_painted(rng, base=(0.82, 0.78, 0.7)),
                                      tile=4.0))

    b.add_quad(ground, [[-60, -60, 0], [60, -60, 0], [60, 60, 0], [-60, 60, 0]])
    x0, x1, y0, y1 = -18.0, 18.0, -12.0, 12.0
    b.add_box(stone, [x0 - 0.5, y0 - 0.5, 0], [x1 + 0.5, y1 + 0.5, 2.0], faces="+x -x +y -y +z")
    b.add_box(facade, [x0, y0, 2.0], [x1, y1, 14.0], faces="+x -x +y -y")
    b.add_gable_roof(roof, gable, x0, x1, y0, y1, 14.0, 19.0, overhang=0.8)
    # Rows of windows on the long walls, fewer on the short ones.
    for z in (4.0, 9.0):
        for x in np.arange(-15.0, 15.1, 4.0):
            if abs(x) < 3:
                continue
            b.add_box(glass, [x - 1.0, y0 - 0.2, z], [x + 1.0, y0, z + 3.0], faces="-y +x -x +z -z")
            b.add_box(glass, [x - 1.0, y1, z], [x + 1.0, y1 + 0.2, z + 3.0], faces="+y +x -x +z -z")
        for y in (-6.0, 6.0):
            b.add_box(glass, [x1, y - 1.0, z], [x1 + 0.2, y + 1.0, z + 3.0], faces="+x +y -y +z -z")
            b.add_box(glass, [x0 - 0.2, y - 1.0, z], [x0, y + 1.0, z + 3.0], faces="-x +y -y +z -z")
    # Four corner towers with conical roofs.
    for tx in (x0, x1):
        for ty in (y0, y1):
            b.add_cylinder(stone, (tx, ty), 3.5, 0.0, 22.0, segments=24, caps=False)
            b.add_cone(roof, (tx, ty), 4.2, 22.0, 30.0, segments=24)
    # Central drum and dome through the ridge.
    b.add_cylinder(facade, (0.0, 0.0), 6.5, 14.0, 21.0, segments=32, caps=False)
    b.add_dome(copper, (0.0, 0.0, 21.0), 6.5, rings=10, segments=32)
    # Portico on the front (-y): a platform, six columns and a pediment roof.
    b.add_box(stone, [-7.0, -17.0, 0.0], [7.0, y0, 1.5], faces="+x -x -y +z")
    for cx in np.linspace(-6.0, 6.0, 6):
        b.add_cylinder(stone, (cx, -16.0), 0.6, 1.5, 10.0, segments=12, caps=False)
    b.add_box(stone, [-7.0, -17.0, 10.0], [7.0, y0, 11.0], faces="+x -x -y -z")
    b.add_quad(roof, [[7.0, -17.0, 11.0], [7.0, y0, 11.0], [0.0, y0, 14.0], [0.0, -17.0, 14.0]])
    b.add_quad(roof, [[-7.0, y0, 11.0], [-7.0, -17.0, 11.0], [0.0, -17.0, 14.0], [0.0, y0, 14.0]])
    b.add_triangle(gable, [[-7.0, -17.0, 11.0], [7.0, -17.0, 11.0], [0.0, -17.0, 14.0]])
    return b


def build_vehicle() -> P.MeshBuilder:
    """The quadrotor airframe in its body frame B (x forward, z up): a body, four arms
    along +-x and +-y (Drake's QuadrotorPlant rotor layout, arm 0.175 m), rotor discs,
    and a gimbal housing under the body."""
    rng = _rng("vehicle")
    b = P.MeshBuilder()
    dark = b.add_material(P.Material("carbon", P.texture_tiles(rng, colors=((0.15, 0.15, 0.17),
                                                                            (0.22, 0.22, 0.25)),
                                                               n=16, grout=0.0), tile=0.05))
    red = b.add_material(P.Material("rotor", P.texture_painted(rng, base=(0.9, 0.2, 0.15),
                                                               amount=0.1, size=64), tile=0.1))
    b.add_box(dark, [-0.06, -0.06, -0.025], [0.06, 0.06, 0.025])
    b.add_box(dark, [-0.175, -0.012, -0.01], [0.175, 0.012, 0.01])
    b.add_box(dark, [-0.012, -0.175, -0.01], [0.012, 0.175, 0.01])
    for x, y in ((0.175, 0), (0, 0.175), (-0.175, 0), (0, -0.175)):
        b.add_cylinder(red, (x, y), 0.09, 0.012, 0.02, segments=20)
    b.add_box(red, [0.04, -0.02, -0.07], [0.08, 0.02, -0.03])  # nose marker / gimbal housing
    return b


BUILDERS = {"cabin": build_cabin, "childroom": build_childroom, "alexander": build_alexander,
            "vehicle": build_vehicle}


def main(argv=None) -> int:
    names = (argv if argv is not None else sys.argv[1:]) or list(BUILDERS)
    for name in names:
        if name not in BUILDERS:
            print(f"unknown scene '{name}'; expected one of {sorted(BUILDERS)}", file=sys.stderr)
            return 2
        builder = BUILDERS[name]()
        out = SCENES_DIR / name / f"{name}.obj"
        if name == "vehicle":
            out = SCENES_DIR.parent / "vehicle" / "quadrotor.obj"
        out.parent.mkdir(parents=True, exist_ok=True)
        builder.write_obj(out)
        print(f"{name}: {builder.triangle_count()} triangles -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
