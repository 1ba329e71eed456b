import onnx
import torch

from mtlpose.data.dataset import DataInfo
from mtlpose.data.toy import TOY_KEYPOINTS
from mtlpose.model.network import build_network, count_params
from mtlpose.training.export import export_onnx, inference_net
from mtlpose.training.module import load_tasks


def test_export_drops_auxiliary_heads(tmp_path):
    tasks = load_tasks(["heatmap", "bbox", "segmentation"])
    for t in tasks:
        t.setup(DataInfo(18, TOY_KEYPOINTS, (64, 64), ("mask",)))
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
