import json
import shutil

import cv2
import numpy as np
import pytest
import torch

from mtlpose.data.dataset import SpacecraftDataset
from mtlpose.data.format import DatasetError, mask_path
from mtlpose.data.toy import write_toy_dataset
from mtlpose.geometry import project_body_points
from mtlpose.training.module import load_tasks


def tasks_for(ds_or_info, *names):
    info = ds_or_info.info if hasattr(ds_or_info, "info") else ds_or_info
    tasks = load_tasks(names)
    for t in tasks:
        t.setup(info)
    return tasks


def test_shape_only_the_tasks_targets(toy_root):
    ds = SpacecraftDataset(toy_root, "train", image_size=64)
    s = ds[0]
    assert "box" in s and "heatmaps" not in s and "mask" not in s  # the box is a label
    ds = SpacecraftDataset(toy_root, "train", image_size=64, tasks=tasks_for(ds, "heatmap", "segmentation"))
    s = ds[0]
    assert s["image"].shape == (3, 64, 64)
    assert s["heatmaps"].shape == (18, 16, 16) and s["mask"].shape == (1, 16, 16)


def test_value_mask_target_is_the_area_resized_mask(toy_root):
    """S's target: the mask file area-resized to the stride-4 map, foreground where over half."""
    plain = SpacecraftDataset(toy_root, "train", image_size=64)
    ds = SpacecraftDataset(toy_root, "train", image_size=64, tasks=tasks_for(plain, "segmentation"))
    m = cv2.imread(str(mask_path(toy_root, ds.records[2])), cv2.IMREAD_GRAYSCALE)
    expected = (cv2.resize(m, (16, 16), interpolation=cv2.INTER_AREA) > 127).astype(np.float32)
    assert expected.any() and np.array_equal(ds[2]["mask"][0].numpy(), expected)


def test_value_labels_rescaled_consistently(toy_root):
    ds = SpacecraftDataset(toy_root, "train", image_size=(64, 96))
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
    ds = SpacecraftDataset(root, "train", image_size=64, keypoints_path=kp_file)
    ds = SpacecraftDataset(
        root, "train", image_size=64, tasks=tasks_for(ds, "heatmap"), keypoints_path=kp_file
    )
    s = ds[0]
    assert ds.info.labels == () and s["heatmaps"].shape == (18, 16, 16)
    kp = project_body_points(ds.points_body, s["q"].double(), s["t"].double(), s["K"].double()).float()
    assert torch.allclose(kp, s["keypoints"], atol=1e-4)
    assert torch.allclose(s["box"][:2], kp.min(0).values.clamp(min=0), atol=1e-4)
    with pytest.raises(DatasetError, match="label.*mask.*task S"):
        SpacecraftDataset(
            root, "train", image_size=64, tasks=tasks_for(ds, "segmentation"), keypoints_path=kp_file
        )


def test_cache_returns_same_image(toy_root):
    ds = SpacecraftDataset(toy_root, "test", image_size=32, cache=True)
    a = ds[1]["image"]
    assert 1 in ds._images
    assert torch.equal(a, ds[1]["image"])


def test_error_missing_image(tmp_path):
    root = write_toy_dataset(tmp_path / "ds", {"train": 2})
    recs = json.loads((root / "train.json").read_text())
    (root / "images" / recs[0]["filename"]).unlink()
    with pytest.raises(DatasetError, match="not found"):
        SpacecraftDataset(root, "train", image_size=32)
