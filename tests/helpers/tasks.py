"""The four tasks set up for the toy data: what the network tests build their networks for."""

from mtlpose.data.dataset import DataInfo
from mtlpose.data.toy import TOY_KEYPOINTS
from mtlpose.training.module import load_tasks


def make_tasks(size=64):
    """P, H, B and S from their configs, set up for ``size`` x ``size`` toy images with masks."""
    info = DataInfo(18, TOY_KEYPOINTS, (size, size), ("mask",))
    tasks = load_tasks(["pose", "heatmap", "bbox", "segmentation"], {"pose": {"depth_offset_m": 0.0}})
    for t in tasks:
        t.setup(info)
    return tasks
