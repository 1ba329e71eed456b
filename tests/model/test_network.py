import torch

from mtlpose.model.network import build_network
from tests.helpers.tasks import make_tasks


def test_value_param_counts_paper_table2():
    tasks = make_tasks()
    net = build_network(
        tasks, backbone={"name": "efficientnet_b0", "pretrained": False}, neck={"width": 64, "depth": 3}
    )
    counts = net.param_counts({t.name: t.code for t in tasks})
    assert counts["H"] == 48_082
    assert counts["S"] == 45_889
    assert counts["B"] == 18_852
    assert counts["P"] == 90_116
    assert counts["encoder"] == 3_595_388  # SPNv2's EfficientNet-B0 features[0:8]
    assert counts["backbone"] == 3_825_348  # the paper's Table 2 says 3,824,772 (see bifpn.py)
    assert counts["total"] == counts["backbone"] + 48_082 + 45_889 + 18_852 + 90_116


def test_shape_forward_all_heads():
    tasks = make_tasks(64)
    net = build_network(
        tasks, backbone={"name": "test_efficientnet", "pretrained": False}, neck={"width": 16, "depth": 1}
    )
    out = net(torch.rand(2, 3, 64, 64))
    n_anchors = 9 * (8 * 8 + 4 * 4 + 2 * 2 + 1 + 1)
    assert out["pose"]["anchor_logits"].shape == (2, n_anchors)
    assert out["pose"]["rot6d"].shape == (2, n_anchors, 6)
    assert out["pose"]["trans"].shape == (2, n_anchors, 3)
    assert out["heatmap"].shape == (2, 18, 16, 16)
    assert out["bbox"].shape == (2, n_anchors, 4)
    assert out["segmentation"].shape == (2, 1, 16, 16)


def test_bn_momentum_override():
    tasks = make_tasks(64)[1:2]
    net = build_network(
        tasks,
        backbone={"name": "test_efficientnet", "pretrained": False},
        neck={"width": 16, "depth": 1},
        bn_momentum={"neck": 0.2, "heads": None},
    )
    neck_m = {m.momentum for m in net.neck.modules() if isinstance(m, torch.nn.BatchNorm2d)}
    head_m = {m.momentum for m in net.heads.modules() if isinstance(m, torch.nn.BatchNorm2d)}
    assert neck_m == {0.2}
    assert head_m == {0.003}  # SPNv2 head default kept


def test_channels_last_computes_the_same_function_and_gradients():
    nets = []
    for cl in (False, True):
        torch.manual_seed(0)
        nets.append(
            build_network(
                make_tasks(64),
                backbone={"name": "test_efficientnet", "pretrained": False},
                neck={"width": 16, "depth": 1},
                channels_last=cl,
            ).eval()
        )
    assert nets[1].backbone.body.conv_stem.weight.is_contiguous(memory_format=torch.channels_last)
    x = torch.rand(2, 3, 64, 64)
    a, b = nets[0](x), nets[1](x)
    torch.testing.assert_close(a["heatmap"], b["heatmap"], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(a["pose"]["rot6d"], b["pose"]["rot6d"], rtol=1e-4, atol=1e-5)
    for out in (a, b):
        (out["heatmap"].square().mean() + out["segmentation"].mean()).backward()
    torch.testing.assert_close(
        nets[0].neck.last_shared_params()[0].grad,
        nets[1].neck.last_shared_params()[0].grad,
        rtol=1e-4,
        atol=1e-6,
    )
