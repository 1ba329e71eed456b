import json
import os

import numpy as np
import pytest

from mtlpose.data.format import SPLITS, read_camera, read_keypoints, read_split
from mtlpose.geometry import Camera, project_body_points
from mtlpose.render.config import (
    ModelConf,
    PosesConf,
    RenderConfig,
    RenderConfigError,
    SplitsConf,
    TrajectoryConf,
)
from mtlpose.render.dataset import DatasetRenderer, assign_splits, render_dataset, shard_indices
from mtlpose.render.writer import read_png
from tests.helpers.render import small_settings

pytestmark = pytest.mark.render


def _all_records(root):
    return {r.filename: r for s in SPLITS for r in read_split(root, s)}


def _files(root):
    """Every final file below root, relative path -> bytes (temp files and logs excluded)."""
    out = {}
    for dirpath, _, names in os.walk(root):
        for n in names:
            p = os.path.join(dirpath, n)
            out[os.path.relpath(p, root)] = open(p, "rb").read()
    return out


def test_output_follows_dataset_format(small_dataset):
    recs = _all_records(small_dataset)
    assert sorted(recs) == [f"img{i:06d}.png" for i in range(6)]
    cam = read_camera(small_dataset)
    assert (cam.width, cam.height) == (48, 48) and cam.render_resolution == (96, 96)
    np.testing.assert_allclose(cam.K, Camera(48, 48, 35.0).K)
    names, pts = read_keypoints(small_dataset)
    assert len(names) == 18 and pts.shape == (18, 3)
    img = read_png(small_dataset / "images" / "img000000.png")
    assert img.shape == (48, 48, 3) and img.dtype == np.uint8
    assert (small_dataset / "contact_sheet.png").is_file()
    counts = [len(read_split(small_dataset, s)) for s in SPLITS]
    assert sum(counts) == 6
    # The split files hold the labels as written.
    for s in SPLITS:
        for rec in json.loads((small_dataset / f"{s}.json").read_text()):
            label = small_dataset / "labels" / rec["filename"].replace(".png", ".json")
            assert rec == json.loads(label.read_text())
            assert rec["mask"] == f"masks/{rec['filename']}" and rec["index"] == int(rec["filename"][3:9])


def test_labels_are_projection_of_keypoints_file(small_dataset):
    """(2) keypoints_px = K (R p + t) of keypoints.json with the record's pose, at the written size."""
    cam = read_camera(small_dataset)
    _, pts = read_keypoints(small_dataset)
    for rec in _all_records(small_dataset).values():
        uv = project_body_points(pts, rec.q_vbs2tango_true, rec.r_Vo2To_vbs_true, cam.K).numpy()
        np.testing.assert_allclose(rec.keypoints_px, uv, atol=1e-6)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        assert rec.keypoints_visible == inside.tolist()


def test_bbox_is_mask_extent(small_dataset):
    """(3) the mask is non-empty for in-frame targets and the bbox is its exact extent."""
    for rec in _all_records(small_dataset).values():
        m = read_png(small_dataset / rec.mask) > 127
        assert m.any()
        assert set(np.unique(read_png(small_dataset / rec.mask))) <= {0, 255}
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        assert rec.bbox_xyxy == [cols[0], rows[0], cols[-1] + 1, rows[-1] + 1]


def test_close_range_flags_keypoints_outside(tmp_path):
    s = small_settings(tmp_path, num_images=1, poses=PosesConf(range_m=[1.0, 1.0]))
    r = DatasetRenderer(s)
    _, _, rec = r.render_image(0)
    assert not all(rec.keypoints_visible) and len(rec.keypoints_px) == 18


def test_same_seed_same_labels_and_pixels(tmp_path, small_dataset):
    """(4) the same seed gives identical labels (and pixels on the same variant)."""
    render_dataset(small_settings(tmp_path / "again"))
    a, b = _files(small_dataset), _files(tmp_path / "again")
    assert a.keys() == b.keys()
    for k in a:
        if k.startswith(("labels", "masks", "images")) or k.endswith(".json"):
            assert a[k] == b[k], k
    other = small_settings(tmp_path / "other", seed=4)
    render_dataset(other)
    assert _files(tmp_path / "other")["labels/img000000.json"] != a["labels/img000000.json"]


def test_shards_are_disjoint_and_merge_to_the_whole(tmp_path, small_dataset):
    """(4) different shards render disjoint images; together they give the unsharded dataset."""
    sets = [set(shard_indices(6, k, 2)) for k in range(2)]
    assert not sets[0] & sets[1] and sets[0] | sets[1] == set(range(6))
    root = tmp_path / "sharded"
    render_dataset(small_settings(root, shard=0, num_shards=2))
    assert sorted(os.listdir(root / "images")) == [f"img{i:06d}.png" for i in sorted(sets[0])]
    assert not (root / "train.json").exists()
    render_dataset(small_settings(root, shard=1, num_shards=2))
    a, b = _files(small_dataset), _files(root)
    for k in a:
        if not k.endswith("contact_sheet.png"):
            assert a[k] == b[k], k


def test_interrupted_render_resumes_to_same_result(tmp_path, small_dataset):
    """(5) stop after 2 images (plus a leftover temp file), resume: equal to the uninterrupted run."""
    root = tmp_path / "resumed"
    r = DatasetRenderer(small_settings(root))
    assert r.run(limit=2) == 2
    (root / "images" / ".img000002.png.abc.tmp").write_bytes(b"half")
    # An image file without its label (the process died before the label) is rendered again.
    (root / "images" / "img000003.png").write_bytes(b"broken")
    render_dataset(small_settings(root))
    a, b = _files(small_dataset), _files(root)
    b.pop("images/.img000002.png.abc.tmp")
    assert a.keys() == b.keys()
    for k in a:
        if not k.endswith("contact_sheet.png"):
            assert a[k] == b[k], k


def test_complete_dataset_is_left_alone(tmp_path, caplog):
    root = tmp_path / "done"
    render_dataset(small_settings(root, num_images=2))
    before = {p: p.stat().st_mtime_ns for p in root.rglob("*")}
    with caplog.at_level("INFO"):
        render_dataset(small_settings(root, num_images=2))
    assert "complete" in caplog.text
    assert {p: p.stat().st_mtime_ns for p in root.rglob("*")} == before


def test_other_settings_in_same_folder_are_refused(tmp_path):
    root = tmp_path / "x"
    render_dataset(small_settings(root, num_images=2))
    with pytest.raises(RenderConfigError, match="spp"):
        render_dataset(small_settings(root, num_images=2, spp=8))


def test_splits_fractions_and_disjoint():
    s = RenderConfig(out_dir="unused", num_images=1000)
    sp = assign_splits(s)
    assert [len(sp[k]) for k in SPLITS] == [700, 200, 100]
    assert sorted(sum(sp.values(), [])) == list(range(1000))


def test_trajectory_splits_keep_sequences_whole():
    poses = PosesConf(trajectory=TrajectoryConf(sequence_length=50))
    s = RenderConfig(out_dir="unused", num_images=1000, mode="trajectory", poses=poses)
    for idx in assign_splits(s).values():
        seqs = {i // 50 for i in idx}
        assert len(idx) == 50 * len(seqs)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(spp=0), "spp"),
        (dict(spp=-3), "spp"),
        (dict(shard=2, num_shards=2), "shard"),
        (dict(write_resolution=(128, 128)), "write resolution"),
        (dict(method="tiles"), "unknown method"),
        (dict(splits=SplitsConf(0.5, 0.2, 0.1)), "sum to 1"),
        (dict(splits=SplitsConf(1.1, -0.1, 0.0)), "non-negative"),
        (dict(png_compression=10), "png_compression"),
        (dict(model=ModelConf(kind="stl")), "unknown model.kind"),
    ],
)
def test_bad_settings_raise_one_clear_error(tmp_path, kw, match):
    """(6) bad options fail before any rendering, naming the option."""
    with pytest.raises(RenderConfigError, match=match):
        small_settings(tmp_path, **kw)


def test_unreadable_cad_file_is_a_config_error(tmp_path):
    kp = tmp_path / "kp.json"
    kp.write_text(json.dumps({"names": ["a"], "points_body_m": [[0, 0, 0]]}))
    model = ModelConf(
        kind="cad", parts=[{"file": str(tmp_path / "nope.obj"), "material": "gold_mli"}], keypoints=str(kp)
    )
    with pytest.raises(RenderConfigError, match="cannot read CAD file .*nope.obj"):
        render_dataset(small_settings(tmp_path / "cad", model=model))
    bad = tmp_path / "bad.obj"
    bad.write_text("this is not an obj file\nf 1 2 3\n")
    model.parts[0]["file"] = str(bad)
    with pytest.raises(RenderConfigError, match="bad.obj"):
        render_dataset(small_settings(tmp_path / "cad2", model=model))


def test_cad_model_renders(tmp_path):
    """A user OBJ (a 0.4 m cube) with its own keypoints file renders and labels like the built-in one."""
    from mtlpose.render.tango import box_mesh

    v, f = box_mesh([-0.2, -0.2, -0.2], [0.2, 0.2, 0.2])
    obj = tmp_path / "cube.obj"
    obj.write_text(
        "".join(f"v {a} {b} {c}\n" for a, b, c in v * 1000)
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
    )
    kp = tmp_path / "kp.json"
    kp.write_text(json.dumps({"names": [f"c{i}" for i in range(8)], "points_body_m": v.tolist()}))
    model = ModelConf(
        kind="cad", parts=[{"file": str(obj), "material": "gold_mli"}], keypoints=str(kp), scale=0.001
    )
    root = tmp_path / "cad"
    render_dataset(small_settings(root, num_images=2, model=model))
    for rec in _all_records(root).values():
        m = read_png(root / rec.mask) > 127
        uv = np.array(rec.keypoints_px)
        # The mask of a convex cube lies inside the box of its projected corners.
        ys, xs = np.nonzero(m)
        assert xs.min() + 0.5 >= uv[:, 0].min() and xs.max() + 0.5 <= uv[:, 0].max()
        assert ys.min() + 0.5 >= uv[:, 1].min() and ys.max() + 0.5 <= uv[:, 1].max()
