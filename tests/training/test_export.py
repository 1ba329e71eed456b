import onnx
import torch

from mtlpose.data.dataset import DataInfo
from mtlpose.data.toy import TOY_KEYPOINTS
from mtlpose.model.network import build_network, count_params
from mtlpose.tasks.bbox import BBoxTask
from mtlpose.tasks.heatmap import HeatmapTask
from mtlpose.tasks.segmentation import SegmentationTask
from mtlpose.training.export import export_onnx, inference_net


def test_export_drops_auxiliary_heads(tmp_path):
    tasks = [
        HeatmapTask(
            stride=4,
            sigma=2.0,
            reduction="sum",
            threshold=0.5,
            threshold_step=0.1,
            min_threshold=0.1,
            min_keypoints=6,
            ransac_px=4.0,
            max_depth_m=50.0,
        ),
        BBoxTask(
            num_anchors=9,
            depth=3,
            anchor_scale=4.0,
            anchor_scales=[1.0, 2 ** (1 / 3), 2 ** (2 / 3)],
            anchor_ratios=[[1, 1], [1.4, 0.7], [0.7, 1.4]],
            pos_iou=0.5,
            neg_iou=0.4,
            match_best=True,
        ),
        SegmentationTask(stride=4, loss="mse"),
    ]
    for t, name in zip(tasks, ("heatmap", "bbox", "segmentation"), strict=True):
        t.name = name
        t.setup(DataInfo(18, TOY_KEYPOINTS, (64, 64), True))
    net = build_network(
        tasks, backbone={"name": "test_efficientnet", "pretrained": False}, neck={"width": 16, "depth": 1}
    ).eval()
    n = export_onnx(net, tasks, tmp_path / "m.onnx", (64, 64))
    expected = count_params(net.backbone) + count_params(net.neck) + count_params(net.heads["heatmap"])
    assert n == expected < count_params(net)
    model = onnx.load(str(tmp_path / "m.onnx"))
    onnx.checker.check_model(model)
    assert [o.name for o in model.graph.output] == ["heatmap"]
    inf = inference_net(net, tasks)
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        assert torch.allclose(inf(x)[0], net(x)["heatmap"], atol=1e-5)
