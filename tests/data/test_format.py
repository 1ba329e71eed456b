"""The dataset format: round trip, SPEED+ compatibility, frame convention and clear errors."""

import json
import shutil

import numpy as np
import pytest

from mtlpose.data import format as fmt
from mtlpose.geometry import Camera, project_body_points

NAMES = ["a", "b", "c"]
PTS = np.array([[0.1, 0.2, 0.3], [-0.3, 0.1, 0.0], [0.2, -0.4, 0.25]])


def _make(root, n=3):
    cam = Camera(256, 256, 35.0)
    fmt.write_camera(root, fmt.CameraInfo.from_camera(cam, render_resolution=(1024, 1024)))
    fmt.write_keypoints(root, NAMES, PTS)
    (root / "images").mkdir()
    recs = []
    rng = np.random.default_rng(0)
    for i in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        t = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(3, 10)]
        kp = project_body_points(PTS, q, t, cam.K).numpy()
        name = f"img{i:06d}.png"
        (root / "images" / name).write_bytes(b"")
        recs.append(fmt.Record(name, q.tolist(), t, kp.tolist(), [True] * 3, [0, 0, 10, 10]))
    fmt.write_split(root, "train", recs)
    return cam, recs


def test_round_trip(tmp_path):
    cam, recs = _make(tmp_path)
    info = fmt.read_camera(tmp_path)
    assert info.K == pytest.approx(cam.K)
    assert (info.width, info.height, info.render_resolution) == (256, 256, (1024, 1024))
    names, pts = fmt.read_keypoints(tmp_path)
    assert names == NAMES and pts == pytest.approx(PTS)
    back = fmt.read_split(tmp_path, "train", num_keypoints=3)
    assert [r.to_json() for r in back] == [r.to_json() for r in recs]


def test_convention_labels_are_projections_of_keypoints(tmp_path):
    _make(tmp_path)
    info = fmt.read_camera(tmp_path)
    _, pts = fmt.read_keypoints(tmp_path)
    for r in fmt.read_split(tmp_path, "train"):
        uv = project_body_points(pts, r.q_vbs2tango_true, r.r_Vo2To_vbs_true, info.K).numpy()
        assert uv == pytest.approx(np.asarray(r.keypoints_px), abs=1e-9)


def test_reads_speedplus_layout(tmp_path):
    """SPEED+: camera.json one level above synthetic/, records with only the SPEED+ keys."""
    syn = tmp_path / "speedplusv2" / "synthetic"
    (syn / "images").mkdir(parents=True)
    (syn / "images" / "img000001.jpg").write_bytes(b"")
    cam = {
        "Nu": 1920,
        "Nv": 1200,
        "ppx": 5.86e-6,
        "ppy": 5.86e-6,
        "fx": 0.0176,
        "fy": 0.0176,
        "ccx": 960,
        "ccy": 600,
        "cameraMatrix": [[2988.58, 0, 960], [0, 2988.34, 600], [0, 0, 1]],
        "distCoeffs": [-0.2238, 0.5141, -0.00066, -0.00021, -0.1312],
    }
    (tmp_path / "speedplusv2" / "camera.json").write_text(json.dumps(cam))
    rec = {
        "filename": "img000001.jpg",
        "q_vbs2tango_true": [0.5, 0.5, 0.5, 0.5],
        "r_Vo2To_vbs_true": [0.1, -0.2, 6.0],
    }
    (syn / "train.json").write_text(json.dumps([rec]))
    info = fmt.read_camera(syn)
    assert (info.width, info.height) == (1920, 1200) and info.dist[0] == pytest.approx(-0.2238)
    (r,) = fmt.read_split(syn, "train")
    assert r.keypoints_px is None and r.mask is None and fmt.mask_path(syn, r) is None


def test_errors_name_the_file_and_record(tmp_path):
    _make(tmp_path)
    path = tmp_path / "train.json"
    data = json.loads(path.read_text())
    (tmp_path / "images" / data[1]["filename"]).unlink()
    with pytest.raises(fmt.DatasetError, match=r"train\.json: record 1: image .*img000001\.png not found"):
        fmt.read_split(tmp_path, "train")
    data[2]["keypoints_px"] = [[1, 2]]
    path.write_text(json.dumps(data))
    with pytest.raises(
        fmt.DatasetError, match=r"record 2 \(img000002\.png\): keypoints_px has shape \(1, 2\)"
    ):
        fmt.read_split(tmp_path, "train", num_keypoints=3, check_files=False)
    del data[0]["q_vbs2tango_true"]
    path.write_text(json.dumps(data))
    with pytest.raises(fmt.DatasetError, match=r"record 0 \(img000000\.png\): missing q_vbs2tango_true"):
        fmt.read_split(tmp_path, "train", check_files=False)
    with pytest.raises(fmt.DatasetError, match=r"validation\.json: file not found"):
        fmt.read_split(tmp_path, "validation")
    shutil.rmtree(tmp_path / "images")
    (tmp_path / "keypoints.json").write_text("{bad json")
    with pytest.raises(fmt.DatasetError, match=r"keypoints\.json: not valid JSON"):
        fmt.read_keypoints(tmp_path)


def test_atomic_write_leaves_no_temp_files(tmp_path):
    fmt.atomic_write(tmp_path / "x.json", "1")
    fmt.atomic_write(tmp_path / "x.json", "2")
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"] and (tmp_path / "x.json").read_text() == "2"
