"""A procedural Tango model, its 18 named keypoints, and loading a user CAD model instead.

Convention:
    Tango body frame of the SPEED keypoints (``tangoPoints.mat``), metres: the bus spans
    x in [-0.37, 0.37], y in [-0.264, 0.304], z in [0, 0.30]; the solar panel lies on top with its
    upper face at z = 0.3215; the three whip antennas run roughly in the plane z ~ 0.25.

The 11 SPEED keypoints (4 panel corners, 4 bus-bottom corners, 3 antenna tips) are used as published.
The 4 bus-top corners follow from the bus height (0.30 m), and the 3 antenna bases from the
third-party 18-point reconstruction of the same satellite (lava1302, SPEC2021), which agrees with
the SPEED points to about 1 cm. Each antenna is a straight 0.28 m rod from its base to its tip.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mtlpose.data.format import DatasetError, read_keypoints

SPEED_KEYPOINTS_M = np.array(
    [
        [-0.37, -0.385, 0.3215],
        [-0.37, 0.385, 0.3215],
        [0.37, 0.385, 0.3215],
        [0.37, -0.385, 0.3215],
        [-0.37, -0.264, 0.0],
        [-0.37, 0.304, 0.0],
        [0.37, 0.304, 0.0],
        [0.37, -0.264, 0.0],
        [-0.5427, 0.4877, 0.2535],
        [0.5427, 0.4877, 0.2591],
        [0.305, -0.579, 0.2515],
    ]
)
"""(11, 3) the SPEED/SPEED+ keypoints in their published order."""

BUS_LO = np.array([-0.37, -0.264, 0.0])
BUS_HI = np.array([0.37, 0.304, 0.30])
PANEL_LO = np.array([-0.37, -0.385, 0.3015])
PANEL_HI = np.array([0.37, 0.385, 0.3215])
ANTENNA_RADIUS_M = 0.005
# (tip, base) per antenna; a base sits on a short mount standing off the bus side wall.
ANTENNAS = (
    (SPEED_KEYPOINTS_M[8], np.array([-0.300, 0.348, 0.2535])),
    (SPEED_KEYPOINTS_M[9], np.array([0.300, 0.348, 0.2591])),
    (SPEED_KEYPOINTS_M[10], np.array([0.305, -0.299, 0.2515])),
)


def _bus_corners() -> tuple[list[str], list[np.ndarray]]:
    names, pts = [], []
    for level, z in (("bottom", BUS_LO[2]), ("top", BUS_HI[2])):
        for xs, x in (("-x", BUS_LO[0]), ("+x", BUS_HI[0])):
            for ys, y in (("-y", BUS_LO[1]), ("+y", BUS_HI[1])):
                names.append(f"bus_{level}_{xs}{ys}")
                pts.append(np.array([x, y, z]))
    return names, pts


def tango_keypoints() -> tuple[list[str], np.ndarray]:
    """The 18 named keypoints: 8 bus corners, 4 panel corners, 3 antenna tips, 3 antenna bases.

    Returns:
        names (18 strings) and (18, 3) body-frame points in metres.
    """
    names, pts = _bus_corners()
    for i, p in enumerate(SPEED_KEYPOINTS_M[:4]):
        names.append(f"panel_corner_{i + 1}")
        pts.append(p)
    for i, (tip, _) in enumerate(ANTENNAS):
        names.append(f"antenna_tip_{i + 1}")
        pts.append(tip)
    for i, (_, base) in enumerate(ANTENNAS):
        names.append(f"antenna_base_{i + 1}")
        pts.append(base)
    return names, np.stack(pts)


# Physically based materials (Mitsuba BSDF dicts). MLI foil is a rough conductor; solar cells are a
# dark substrate under a smooth glass cover, i.e. a specular dielectric coating.
MATERIALS: dict[str, dict] = {
    "gold_mli": {"type": "roughconductor", "material": "Au", "distribution": "ggx", "alpha": 0.4},
    "silver_mli": {"type": "roughconductor", "material": "Ag", "distribution": "ggx", "alpha": 0.35},
    "aluminium": {"type": "roughconductor", "material": "Al", "distribution": "ggx", "alpha": 0.3},
    "solar_cell": {
        "type": "roughplastic",
        "distribution": "ggx",
        "alpha": 0.04,
        "int_ior": 1.5,
        "diffuse_reflectance": {"type": "rgb", "value": [0.012, 0.018, 0.06]},
    },
    "black_paint": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.03, 0.03, 0.03]}},
    "white_paint": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.8, 0.8, 0.8]}},
    # Black surface that glows with unit radiance (markers for camera checks).
    "emitter": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
}


@dataclass
class Part:
    """One mesh with one material.

    Attributes:
        name: shape id in the Mitsuba scene.
        material: key of :data:`MATERIALS`.
        vertices: (V, 3) body-frame vertices, metres (procedural parts), or None for a file.
        faces: (F, 3) vertex indices, counter-clockwise seen from outside.
        file: OBJ or PLY path (CAD parts), vertices in ``scale`` units.
        uv: (V, 2) texture coordinates of the vertices (textured parts of the detailed Tango), or None.
    """

    name: str
    material: str
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    file: Path | None = None
    uv: np.ndarray | None = None


@dataclass
class Model:
    """A target: its parts, its keypoints and a scale from file units to metres."""

    parts: list[Part]
    keypoint_names: list[str]
    keypoints_m: np.ndarray
    scale: float = 1.0
    info: dict = field(default_factory=dict)


_BOX_FACES = {
    "-x": [(0, 2, 6), (0, 6, 4)],  # vertex bit 0: x, bit 1: y, bit 2: z
    "+x": [(1, 5, 7), (1, 7, 3)],
    "-y": [(0, 4, 5), (0, 5, 1)],
    "+y": [(2, 3, 7), (2, 7, 6)],
    "-z": [(0, 1, 3), (0, 3, 2)],
    "+z": [(4, 6, 7), (4, 7, 5)],
}


def _orient_outward(v: np.ndarray, f: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Flip triangles of a convex mesh to face away from ``centre`` (Mitsuba BSDFs are one-sided)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - centre) < 0
    f = f.copy()
    f[inward] = f[inward][:, ::-1]
    return f


def box_mesh(lo, hi, faces: tuple[str, ...] = tuple(_BOX_FACES)) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box with the chosen faces. Returns (8, 3) vertices and (2 * len(faces), 3) faces."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[(hi if (k >> a) & 1 else lo)[a] for a in range(3)] for k in range(8)])
    f = np.array([tri for name in faces for tri in _BOX_FACES[name]])
    return v, _orient_outward(v, f, (lo + hi) / 2)


def tube_mesh(p0, p1, radius: float, sides: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Closed cylinder from ``p0`` to ``p1`` as triangles (meshes render ~4x faster than analytic)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = (p1 - p0) / np.linalg.norm(p1 - p0)
    a = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(axis, a)
    ang = 2 * np.pi * np.arange(sides) / sides
    ring = radius * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)
    v = np.concatenate([p0 + ring, p1 + ring, [p0, p1]])
    c0, c1 = 2 * sides, 2 * sides + 1
    f = []
    for i in range(sides):
        j = (i + 1) % sides
        f += [(i, j, sides + j), (i, sides + j, sides + i), (c0, j, i), (c1, sides + i, sides + j)]
    return v, _orient_outward(v, np.array(f), (p0 + p1) / 2)


def _merge(meshes) -> tuple[np.ndarray, np.ndarray]:
    vs, fs, n = [], [], 0
    for v, f in meshes:
        vs.append(v)
        fs.append(f + n)
        n += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def textured_box(lo, hi, faces: tuple[str, ...], uv_size) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis-aligned box faces with their own 4 vertices each and texture coordinates.

    Args:
        lo, hi: (3,) corners.
        faces: which faces (``-x`` ... ``+z``).
        uv_size: (3,) metres per texture unit along x, y, z; (u, v) of a face are its two in-plane
            coordinates, measured from ``lo``, divided by these.

    Returns:
        (4F, 3) vertices, (2F, 3) outward triangles, (4F, 2) texture coordinates.
    """
    lo, hi, size = np.asarray(lo, float), np.asarray(hi, float), np.asarray(uv_size, float)
    vs, uvs, fs = [], [], []
    for name in faces:
        a = "xyz".index(name[1])
        b, c = [k for k in range(3) if k != a]
        quad = []
        for sb, sc in ((0, 0), (1, 0), (1, 1), (0, 1)):
            p = np.empty(3)
            p[a] = hi[a] if name[0] == "+" else lo[a]
            p[b], p[c] = (hi[b] if sb else lo[b]), (hi[c] if sc else lo[c])
            quad.append(p)
        n = len(vs)
        vs += quad
        uvs += [[(p[b] - lo[b]) / size[b], (p[c] - lo[c]) / size[c]] for p in quad]
        fs += [(n, n + 1, n + 2), (n, n + 2, n + 3)]
    v = np.array(vs)
    return v, _orient_outward(v, np.array(fs), (lo + hi) / 2), np.array(uvs)


def _detailed_parts() -> list[Part]:
    """Parts of the detailed Tango: the same dimensions, textured MLI and panel, round antenna mounts."""
    from mtlpose.render.materials import MLI_TILE_M

    tile = (MLI_TILE_M,) * 3
    v, f, uv = textured_box(BUS_LO, BUS_HI, ("-x", "+x", "-y", "+y", "+z"), tile)
    parts = [Part("bus", "gold_mli", v, f, uv=uv)]
    v, f, uv = textured_box(BUS_LO, BUS_HI, ("-z",), tile)
    parts.append(Part("bus_base", "silver_mli", v, f, uv=uv))
    v, f, uv = textured_box(PANEL_LO, PANEL_HI, ("+z",), PANEL_HI - PANEL_LO)
    parts.append(Part("panel_cells", "solar_panel", v, f, uv=uv))
    parts.append(
        Part(
            "panel_frame",
            "aluminium",
            *_merge(
                [box_mesh(PANEL_LO, PANEL_HI, ("-x", "+x", "-y", "+y", "-z"))]
                + [
                    tube_mesh([x, y, BUS_HI[2]], [x, y, PANEL_LO[2]], 0.018, sides=12)
                    for x in (-0.3, 0.3)
                    for y in (-0.2, 0.24)
                ]
            ),
        )
    )
    mounts, rods = [], []
    for tip, base in ANTENNAS:
        wall = np.array([base[0], BUS_HI[1] if base[1] > 0 else BUS_LO[1], base[2]])
        out = (base - wall) / np.linalg.norm(base - wall)
        # A flange on the wall, a standoff to the base, and a collar where the rod starts.
        mounts.append(tube_mesh(wall, wall + 0.004 * out, 0.022, sides=16))
        mounts.append(tube_mesh(wall, base, 0.009, sides=16))
        axis = (tip - base) / np.linalg.norm(tip - base)
        mounts.append(tube_mesh(base - 0.008 * axis, base + 0.02 * axis, 0.0085, sides=16))
        rods.append(tube_mesh(base, tip, ANTENNA_RADIUS_M, sides=16))
    parts.append(Part("antenna_mounts", "aluminium", *_merge(mounts)))
    parts.append(Part("antennas", "aluminium", *_merge(rods)))
    return parts


def tango_model(detail: bool = False) -> Model:
    """The procedural Tango: gold MLI bus with a silver MLI base, solar panel, three whip antennas.

    Args:
        detail: the detailed model of ``look: realistic`` (wrinkled MLI, cell-grid panel, round
            antenna mounts); False gives the flat-shaded boxes of ``look: simple``, unchanged.
    """
    if detail:
        names, pts = tango_keypoints()
        return Model(_detailed_parts(), names, pts, 1.0, {"kind": "tango", "detail": True})
    sides = ("-x", "+x", "-y", "+y", "+z")
    parts = [
        Part("bus", "gold_mli", *box_mesh(BUS_LO, BUS_HI, sides)),
        Part("bus_base", "silver_mli", *box_mesh(BUS_LO, BUS_HI, ("-z",))),
        Part("panel_cells", "solar_cell", *box_mesh(PANEL_LO, PANEL_HI, ("+z",))),
        # Standoffs between bus top and panel, and the panel frame.
        Part(
            "panel_frame",
            "aluminium",
            *_merge(
                [box_mesh(PANEL_LO, PANEL_HI, ("-x", "+x", "-y", "+y", "-z"))]
                + [
                    box_mesh([x - 0.02, y - 0.02, BUS_HI[2]], [x + 0.02, y + 0.02, PANEL_LO[2]])
                    for x in (-0.3, 0.3)
                    for y in (-0.2, 0.24)
                ]
            ),
        ),
    ]
    mounts, rods = [], []
    for tip, base in ANTENNAS:
        wall_y = BUS_HI[1] if base[1] > 0 else BUS_LO[1]
        y0, y1 = sorted((wall_y, base[1]))
        mounts.append(
            box_mesh([base[0] - 0.015, y0, base[2] - 0.015], [base[0] + 0.015, y1, base[2] + 0.015])
        )
        rods.append(tube_mesh(base, tip, ANTENNA_RADIUS_M))
    parts.append(Part("antenna_mounts", "aluminium", *_merge(mounts)))
    parts.append(Part("antennas", "aluminium", *_merge(rods)))
    names, pts = tango_keypoints()
    return Model(parts, names, pts, 1.0, {"kind": "tango"})


def cad_model(parts: list[dict], keypoints: str | Path, scale: float = 1.0) -> Model:
    """A user model: one OBJ/PLY file per material plus a ``keypoints.json``-format file.

    Args:
        parts: list of ``{"file": path, "material": name}``; Mitsuba ignores OBJ groups and .mtl
            materials, so each material needs its own file.
        keypoints: file with ``names`` and ``points_body_m`` (metres, body frame of the model after
            ``scale``).
        scale: multiplies the file's coordinates to give metres (0.001 for millimetres).

    Raises:
        ValueError: no parts, an unknown material, a file that is missing, unreadable or not OBJ/PLY,
            or an unreadable keypoints file.
    """
    if not parts:
        raise ValueError("model.parts is empty: give at least one {file, material} entry")
    out = []
    for i, p in enumerate(parts):
        path, material = Path(str(p.get("file", ""))), p.get("material", "")
        if material not in MATERIALS:
            raise ValueError(
                f"model part {i} ({path}): unknown material {material!r}; use one of {sorted(MATERIALS)}"
            )
        if path.suffix.lower() not in (".obj", ".ply"):
            raise ValueError(f"model part {i}: {path} is not an .obj or .ply file")
        try:
            with open(path, "rb") as f:
                head = f.read(64)
        except OSError as e:
            raise ValueError(f"model part {i}: cannot read CAD file {path}: {e.strerror}") from e
        if not head:
            raise ValueError(f"model part {i}: CAD file {path} is empty")
        out.append(Part(f"part_{i}", material, file=path))
    try:
        names, pts = read_keypoints(Path("."), Path(str(keypoints)))
    except DatasetError as e:
        raise ValueError(f"model keypoints: {e}") from e
    return Model(out, names, pts, float(scale), {"kind": "cad", "files": [str(p.file) for p in out]})
