import numpy as np
import pytest

from mtlpose.render.tango import (
    SPEED_KEYPOINTS_M,
    box_mesh,
    cad_model,
    tango_keypoints,
    tango_model,
    tube_mesh,
)


def test_keypoints_names_and_count():
    names, pts = tango_keypoints()
    assert pts.shape == (18, 3) and len(set(names)) == 18
    kinds = [n.rsplit("_", 1)[0] if n.startswith(("antenna", "panel")) else n[:3] for n in names]
    assert kinds.count("bus") == 8
    assert kinds.count("panel_corner") == 4
    assert kinds.count("antenna_tip") == 3 and kinds.count("antenna_base") == 3


def test_speed_keypoints_are_a_subset():
    _, pts = tango_keypoints()
    idx = np.linalg.norm(SPEED_KEYPOINTS_M[:, None] - pts[None], axis=-1).argmin(axis=1)  # the closest
    assert len(set(idx.tolist())) == 11
    assert np.abs(pts[idx] - SPEED_KEYPOINTS_M).max() < 0.01


def test_value_dimensions_match_published():
    _, pts = tango_keypoints()
    names, _ = tango_keypoints()
    bus = pts[[i for i, n in enumerate(names) if n.startswith("bus")]]
    span = bus.max(0) - bus.min(0)
    np.testing.assert_allclose(span, [0.74, 0.57, 0.30], atol=0.01)
    tips = pts[[names.index(f"antenna_tip_{i}") for i in (1, 2, 3)]]
    bases = pts[[names.index(f"antenna_base_{i}") for i in (1, 2, 3)]]
    np.testing.assert_allclose(np.linalg.norm(tips - bases, axis=1), 0.28, atol=0.005)


def _outward(v, f, centre):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    return np.einsum("ij,ij->i", n, (a + b + c) / 3 - centre)


def test_meshes_face_outward():
    v, f = box_mesh([0, 0, 0], [1, 2, 3])
    assert f.shape == (12, 3) and np.all(_outward(v, f, np.array([0.5, 1, 1.5])) > 0)
    v, f = tube_mesh([0, 0, 0], [0.3, 0.1, 0.0], 0.005, sides=8)
    assert np.all(_outward(v, f, np.array([0.15, 0.05, 0.0])) > 0)
    # Closed: every edge is shared by exactly two triangles.
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)


def test_model_keypoints_lie_on_geometry():
    model = tango_model()
    verts = np.concatenate([p.vertices for p in model.parts])
    # Every keypoint is a vertex of the mesh or within the antenna radius of one.
    d = np.linalg.norm(model.keypoints_m[:, None] - verts[None], axis=-1).min(1)
    assert d.max() < 0.016


def test_cad_model_errors(tmp_path):
    kp = tmp_path / "kp.json"
    kp.write_text('{"names": ["a"], "points_body_m": [[0, 0, 0]]}')
    with pytest.raises(ValueError, match="cannot read CAD file"):
        cad_model([{"file": str(tmp_path / "missing.obj"), "material": "gold_mli"}], kp)
    with pytest.raises(ValueError, match="unknown material"):
        cad_model([{"file": str(tmp_path / "x.obj"), "material": "cheese"}], kp)
    with pytest.raises(ValueError, match="not an .obj or .ply"):
        cad_model([{"file": str(tmp_path / "x.stl"), "material": "gold_mli"}], kp)
