import json
import shutil

import pytest
import torch

from mtlpose.data.dataset import SpacecraftDataset
from mtlpose.data.format import DatasetError
from mtlpose.data.toy import write_toy_dataset
from mtlpose.geometry import project_body_points

ALL = {"heatmaps": {"stride": 4, "sigma": 2.0}, "box": {}, "mask": {"stride": 4}}


def test_shape_only_requested_targets(toy_root):
    s = SpacecraftDataset(toy_root, "train", image_size=64, targets={"box": {}})[0]
    assert "box" in s and "heatmaps" not in s and "mask" not in s
    s = SpacecraftDataset(toy_root, "train", image_size=64, targets=ALL)[0]
    assert s["image"].shape == (3, 64, 64)
    assert s["heatmaps"].shape == (18, 16, 16) and s["mask"].shape == (1, 16, 16)


def test_value_labels_rescaled_consistently(toy_root):
    ds = SpacecraftDataset(toy_root, "train", image_size=(64, 96), targets={"box": {}})
    s = ds[3]
    # keypoints at the input resolution are the projection with the rescaled K
    kp = project_body_points(ds.points_body, s["q"].double(), s["t"].double(), s["K"].double())
    assert torch.allclose(kp.float(), s["keypoints"], atol=1e-3)
    assert s["K"][0, 0] == pytest.approx(ds.camera.K[0, 0] * 64 / 128)
    assert s["K"][1, 1] == pytest.approx(ds.camera.K[1, 1] * 96 / 128)
    box = s["box"].numpy()
    assert box[0] <= kp[:, 0].min() + 1 and box[2] >= kp[:, 0].max() - 1


def test_convention_speedplus_layout(tmp_path):
    """SPEED+ keeps camera.json one level up, ships no extras and no masks."""
    root = write_toy_dataset(tmp_path / "speedplus" / "synthetic", masks=False, extras=False)
    shutil.move(root / "camera.json", root.parent / "camera.json")
    kp_file = tmp_path / "kps.json"
    shutil.move(root / "keypoints.json", kp_file)
    ds = SpacecraftDataset(
        root,
        "train",
        image_size=64,
        targets={"heatmaps": {"stride": 4, "sigma": 2.0}, "box": {}},
        keypoints_path=kp_file,
    )
    s = ds[0]
    assert not ds.info.has_masks
    kp = project_body_points(ds.points_body, s["q"].double(), s["t"].double(), s["K"].double()).float()
    assert torch.allclose(kp, s["keypoints"], atol=1e-4)
    assert torch.allclose(s["box"][:2], kp.min(0).values.clamp(min=0), atol=1e-4)
    with pytest.raises(DatasetError, match="mask"):
        SpacecraftDataset(
            root, "train", image_size=64, targets={"mask": {"stride": 4}}, keypoints_path=kp_file
        )


def test_cache_returns_same_image(toy_root):
    ds = SpacecraftDataset(toy_root, "test", image_size=32, cache=True)
    a = ds[1]["image"]
    assert 1 in ds._images
    assert torch.equal(a, ds[1]["image"])


def test_error_unknown_target(toy_root):
    with pytest.raises(ValueError, match="unknown targets"):
        SpacecraftDataset(toy_root, "train", image_size=32, targets={"depth": {}})


def test_error_missing_image(tmp_path):
    root = write_toy_dataset(tmp_path / "ds", {"train": 2})
    recs = json.loads((root / "train.json").read_text())
    (root / "images" / recs[0]["filename"]).unlink()
    with pytest.raises(DatasetError, match="not found"):
        SpacecraftDataset(root, "train", image_size=32)
