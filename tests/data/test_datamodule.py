import pytest
import torch

from mtlpose.data.datamodule import SpacecraftDataModule, SplitTooSmallError
from mtlpose.tasks.heatmap import HeatmapTask
from mtlpose.training.module import load_tasks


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
    tasks = load_tasks(["heatmap", "bbox"])
    for t in tasks:
        t.setup(dm.info())
    dm.set_tasks(tasks)
    dm.setup("fit")
    b = next(iter(dm.train_dataloader()))
    assert (
        b["image"].shape == (4, 3, 64, 64)
        and b["heatmaps"].shape == (4, 18, 16, 16)
        and b["box"].shape == (4, 4)
    )
    assert len(dm.val_dataloader().dataset) == 8
    assert dm.datasets["train"].transform is not None and dm.datasets["validation"].transform is None


class ListedHeatmaps(HeatmapTask):
    def collate(self, key, values):
        return list(values)  # e.g. a variable number of objects per image


def test_value_a_task_collates_its_own_targets(toy_root):
    """A task's ``collate`` batches its targets; the labels keep torch's default collation."""
    (task,) = load_tasks(["heatmap"], {"heatmap": {"_target_": f"{__name__}.ListedHeatmaps"}})
    dm = make(toy_root)
    task.setup(dm.info())
    dm.set_tasks([task])
    dm.setup("fit")
    b = next(iter(dm.train_dataloader()))
    assert isinstance(b["heatmaps"], list) and len(b["heatmaps"]) == 4
    assert b["heatmaps"][0].shape == (18, 16, 16) and isinstance(b["q"], torch.Tensor)


def test_error_two_tasks_build_one_target(toy_root):
    dm = make(toy_root)
    with pytest.raises(ValueError, match="same target key.*heatmaps"):
        dm.set_tasks(load_tasks(["heatmap"]) + load_tasks(["heatmap"]))


def test_info(toy_root):
    info = make(toy_root, limit={"train": 4}).info()
    assert info.num_keypoints == 18 and info.image_size == (64, 64) and info.labels == ("mask",)


@pytest.fixture(scope="module")
def eight_train(tmp_path_factory):
    """A dataset whose training split (8 images) is smaller than a batch of 16."""
    from mtlpose.data.toy import write_toy_dataset

    sizes = {"train": 8, "validation": 4, "test": 4}
    return write_toy_dataset(tmp_path_factory.mktemp("small") / "ds", sizes, resolution=64)


def test_training_split_smaller_than_a_batch_fails_before_training(eight_train):
    """drop_last would leave the loader empty and Lightning would 'train' zero steps: refuse instead."""
    from mtlpose.data.format import DatasetError

    dm = make(eight_train, batch_size=16)
    with pytest.raises(DatasetError, match=r"'train' .* has 8 images.*data\.batch_size=16") as err:
        dm.setup("fit")
    assert "data.batch_size=8 or smaller" in str(err.value) and "more training images" in str(err.value)
    dm.setup("test")  # evaluation keeps incomplete batches: only fitting needs a full one
    assert len(dm.test_dataloader()) == 1


def test_training_split_cut_by_limit_names_the_limit(toy_root):
    with pytest.raises(SplitTooSmallError, match=r"has 4 images, cut to data\.limit\.train=4"):
        make(toy_root, batch_size=8, limit={"train": 4}).setup("fit")


def test_training_split_of_exactly_one_batch_trains(eight_train):
    dm = make(eight_train, batch_size=8)
    dm.setup("fit")
    assert len(dm.train_dataloader()) == 1
