"""SPEED+ as a dataset: its layout, its lens, its grayscale non-square JPEGs, its domains.

The folder is a SPEED+-layout copy of our renders with SPEED+'s distortion applied to the images
(``tests/helpers/speedplus.py``); the truth is OpenCV (``cv2.projectPoints``, ``cv2.solvePnP``'s inputs).
"""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
import torch

from mtlpose.data.datamodule import MissingSplitError, SpacecraftDataModule
from mtlpose.data.dataset import SpacecraftDataset
from mtlpose.data.format import DatasetError, read_split
from mtlpose.geometry import quaternion_to_rotation_matrix, speed_score
from mtlpose.training.module import load_tasks
from tests.helpers.speedplus import SPEEDPLUS_DIST, speedplus_keypoints

SIZE = (128, 96)  # from 192 x 120: x scaled by 2/3, y by 4/5


def dataset(root, split="synthetic/train", size=SIZE, tasks=()):
    folder, name = split.split("/")
    return SpacecraftDataset(
        root / folder, name, image_size=size, tasks=tasks, keypoints_path=speedplus_keypoints(root)
    )


def module(root, **kw):
    args = dict(
        root=root,
        image_size=SIZE,
        batch_size=4,
        num_workers=0,
        pin_memory=False,
        augment=None,
        train="synthetic/train",
        validation="synthetic/validation",
        test={"lightbox": "lightbox/test", "sunlamp": "sunlamp/test"},
        keypoints_path=speedplus_keypoints(root),
    )
    return SpacecraftDataModule(**{**args, **kw})


def test_keypoints_are_where_opencv_projects_them_through_the_lens(speedplus_root):
    """Records with a pose only: the keypoints are projected with camera.json's distCoeffs, at the
    non-square input size, to < 0.01 px of cv2.projectPoints with K scaled per axis."""
    ds = dataset(speedplus_root)
    cam = json.loads((speedplus_root / "camera.json").read_text())
    sx, sy = SIZE[0] / cam["Nu"], SIZE[1] / cam["Nv"]
    K = np.diag([sx, sy, 1.0]) @ np.asarray(cam["cameraMatrix"])
    worst = 0.0
    for i in range(len(ds)):
        rec = ds.records[i]
        R = quaternion_to_rotation_matrix(torch.tensor(rec.q_vbs2tango_true, dtype=torch.float64)).numpy()
        ref, _ = cv2.projectPoints(
            ds.points_body,
            cv2.Rodrigues(R)[0],
            np.asarray(rec.r_Vo2To_vbs_true),
            K,
            np.asarray(SPEEDPLUS_DIST),
        )
        worst = max(worst, np.abs(ds[i]["keypoints"].numpy() - ref[:, 0]).max())
    assert worst < 0.01
    np.testing.assert_allclose(ds.K, K, rtol=1e-12)
    # the lens matters at this size: a pinhole projection is off by more than half a pixel somewhere
    pinhole = [np.abs(ds.keypoints(i)[0] - _pinhole(ds, i)).max() for i in range(len(ds))]
    assert max(pinhole) > 0.5


def _pinhole(ds, i):
    ds.dist[:] = 0.0
    try:
        return ds.keypoints(i)[0]
    finally:
        ds.dist[: ds.camera.dist.size] = ds.camera.dist


def test_labels_agree_with_the_distorted_images(speedplus_root):
    """The projected keypoints fall on the target in the distorted image (its mask, distorted by
    the same lens, kept beside the copy as truth) as often as they do on our pinhole renders."""
    ds = dataset(speedplus_root, size=(192, 120))
    assert _on_target(speedplus_root, ds) > 0.88


def test_grayscale_non_square_jpeg_becomes_the_network_input(speedplus_root):
    path = speedplus_root / "synthetic" / "images" / dataset(speedplus_root).records[0].filename
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw.ndim == 2 and raw.shape == (120, 192)  # 1-channel, 1.6:1, as SPEED+'s
    image = dataset(speedplus_root)[0]["image"]
    assert image.shape == (3, SIZE[1], SIZE[0]) and image.dtype == torch.float32
    assert torch.equal(image[0], image[1]) and torch.equal(image[1], image[2])
    expected = cv2.resize(raw, SIZE, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    np.testing.assert_allclose(image[0].numpy(), expected, atol=1e-6)


def test_oracle_heatmaps_give_the_pose_through_the_lens(speedplus_root):
    """Heatmap targets decoded and solved by PnP with the lens give SPEED ~ 0; without it they do not."""
    (task,) = load_tasks(["heatmap"])
    ds = dataset(speedplus_root, size=(192, 120))
    task.setup(ds.info)
    ds = dataset(speedplus_root, size=(192, 120), tasks=[task])
    batch = {
        k: torch.stack([ds[i][k] for i in range(len(ds))])
        for k in ("image", "heatmaps", "K", "dist", "q", "t")
    }
    R_true = quaternion_to_rotation_matrix(batch["q"].double())

    def speed(b):
        dec = task.decode(b["heatmaps"], b)
        assert dec["ok"].all()
        return speed_score(dec["R"], dec["t"], R_true, batch["t"].double())["speed"]

    with_lens = speed(batch)
    without = speed({k: v for k, v in batch.items() if k != "dist"})
    assert with_lens.median() < 1e-3  # measured 2e-7
    assert without.median() > 0.005  # measured 0.018: the lens is 2 px at these images' edges


def test_domains_train_validation_and_test_sets(speedplus_root):
    dm = module(speedplus_root)
    assert dm.test_splits == ["test/lightbox", "test/sunlamp"] and dm.test_domains == ["lightbox", "sunlamp"]
    info = dm.info()
    assert info.num_keypoints == 18 and info.labels == ()  # SPEED+ has no masks
    dm.setup("fit")
    dm.setup("test")
    sizes = {s: len(d) for s, d in dm.datasets.items()}
    assert sizes == {"train": 20, "validation": 8, "test/lightbox": 6, "test/sunlamp": 6}
    loaders = dm.test_dataloader()
    assert [len(loader.dataset) for loader in loaders] == [6, 6]
    files = {s: {r.filename for r in d.records} for s, d in dm.datasets.items()}
    assert files["test/lightbox"] == {r.filename for r in read_split(speedplus_root / "lightbox", "test")}


def test_holdout_when_only_train_json_exists(speedplus_root, tmp_path):
    root = tmp_path / "sp"
    shutil.copytree(speedplus_root, root)
    (root / "synthetic" / "validation.json").unlink()
    shutil.copy(speedplus_keypoints(speedplus_root), tmp_path / "keypoints.json")
    with pytest.raises(MissingSplitError, match=r"data\.validation=null"):
        module(root).check()
    dm = module(root, validation=None, holdout=0.25, split_seed=3)
    dm.setup("fit")
    train = [r.filename for r in dm.datasets["train"].records]
    val = [r.filename for r in dm.datasets["validation"].records]
    assert len(val) == 5 and len(train) == 15 and not set(train) & set(val)
    assert sorted(train + val) == sorted(r.filename for r in read_split(root / "synthetic", "train"))
    again = module(root, validation=None, holdout=0.25, split_seed=3)
    again.setup("fit")
    assert [r.filename for r in again.datasets["validation"].records] == val  # seeded
    other = module(root, validation=None, holdout=0.25, split_seed=4)
    other.setup("fit")
    assert [r.filename for r in other.datasets["validation"].records] != val


def test_every_missing_split_is_named_before_training(speedplus_root, tmp_path):
    root = tmp_path / "sp"
    shutil.copytree(speedplus_root, root)
    shutil.copy(speedplus_keypoints(speedplus_root), tmp_path / "keypoints.json")
    (root / "sunlamp" / "test.json").unlink()
    dm = module(
        root, test={"lightbox": "lightbox/test", "sunlamp": "sunlamp/test", "prisma": "prisma25/test"}
    )
    with pytest.raises(MissingSplitError) as e:
        dm.info()
    msg = str(e.value)
    assert f"{root / 'sunlamp'} has no test.json" in msg and "data.test.sunlamp" in msg
    assert f"folder {root / 'prisma25'} does not exist" in msg and "~data.test.prisma" in msg
    assert "lightbox" not in msg  # present splits are not listed


def test_missing_keypoints_file_names_the_option(speedplus_root, tmp_path):
    with pytest.raises(DatasetError, match=r"data\.keypoints_path=<file>.*tango_keypoints_11\.json"):
        SpacecraftDataset(speedplus_root / "synthetic", "train", image_size=SIZE)
    with pytest.raises(DatasetError, match=r"data\.keypoints_path=.*nowhere\.json: file not found"):
        SpacecraftDataset(
            speedplus_root / "synthetic", "train", image_size=SIZE, keypoints_path=tmp_path / "nowhere.json"
        )


def test_the_shipped_eleven_tango_keypoints_land_on_our_tango(speedplus_root):
    """conf/data/tango_keypoints_11.json (SPEED+'s public keypoints) is in our model's body frame:
    projected with each image's pose, they fall on the rendered target."""
    from mtlpose.paths import CONF

    path = CONF / "data" / "tango_keypoints_11.json"
    ds = SpacecraftDataset(speedplus_root / "synthetic", "train", image_size=(192, 120), keypoints_path=path)
    assert ds.info.num_keypoints == 11
    assert _on_target(speedplus_root, ds) > 0.8


def _on_target(root, ds) -> float:
    """Share of the visible keypoints inside the target's (distorted) mask, dilated by one pixel."""
    hits = total = 0
    for i in range(len(ds)):
        stem = ds.records[i].filename.rsplit(".", 1)[0]
        mask = cv2.imread(str(root / "synthetic" / "masks_truth" / f"{stem}.png"), cv2.IMREAD_GRAYSCALE)
        mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))
        kp, vis = ds.keypoints(i)
        for (u, v), ok in zip(kp, vis, strict=True):
            if ok:
                total, hits = total + 1, hits + bool(mask[int(v), int(u)])
    assert total > 100
    return hits / total
