import pytest

from mtlpose.data.datamodule import SpacecraftDataModule


def make(root, **kw):
    args = dict(root=root, image_size=64, batch_size=4, num_workers=0, pin_memory=False, augment=None)
    args.update(kw)
    return SpacecraftDataModule(**args)


def test_shape_batches(toy_root):
    dm = make(
        toy_root,
        augment={
            "p": 0.5,
            "brightness": 0.1,
            "contrast": 0.1,
            "blur_sigma": [0.5, 1.0],
            "noise_std": [0.01, 0.02],
        },
    )
    dm.request_targets({"heatmaps": {"stride": 4, "sigma": 2.0}})
    dm.request_targets({"box": {}})
    dm.setup("fit")
    b = next(iter(dm.train_dataloader()))
    assert (
        b["image"].shape == (4, 3, 64, 64)
        and b["heatmaps"].shape == (4, 18, 16, 16)
        and b["box"].shape == (4, 4)
    )
    assert len(dm.val_dataloader().dataset) == 8
    assert dm.datasets["train"].transform is not None and dm.datasets["validation"].transform is None


def test_error_conflicting_target_parameters(toy_root):
    dm = make(toy_root)
    dm.request_targets({"heatmaps": {"stride": 4, "sigma": 2.0}})
    with pytest.raises(ValueError, match="conflicting"):
        dm.request_targets({"heatmaps": {"stride": 4, "sigma": 3.0}})


def test_info(toy_root):
    info = make(toy_root, limit={"train": 4}).info()
    assert info.num_keypoints == 18 and info.image_size == (64, 64) and info.has_masks
