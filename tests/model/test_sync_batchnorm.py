"""The multi-GPU path's batch-norm conversion (:func:`mtlpose.model.network.sync_batchnorm`, what
:func:`mtlpose.training.train.for_ranks` applies on GPU ranks) on the paper's network: in eval mode a
synchronised batch norm is its running statistics, so the converted network computes what it did."""

import pytest
import torch
from lightning.pytorch.plugins import TorchSyncBatchNorm
from omegaconf import OmegaConf
from torch import nn

from mtlpose.model.network import build_network, sync_batchnorm
from tests.helpers.configs import compose_config
from tests.helpers.tasks import make_tasks


def _paper_network(freeze: int = 0) -> nn.Module:
    """The paper profile's network (``experiment=paper``: EfficientNet-B0, BiFPN 64 x 3, every head),
    random weights and random running statistics (so that a dropped activation shows)."""
    cfg = compose_config("train", ["experiment=paper", "model.backbone.pretrained=false"])
    model = OmegaConf.to_container(cfg.model, resolve=True)
    del model["_target_"], model["optim"]
    model["backbone"]["freeze"] = freeze
    torch.manual_seed(0)
    net = build_network(make_tasks(128), **model)
    for m in net.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    return net.eval()


def _outputs(net: nn.Module, x: torch.Tensor) -> list[torch.Tensor]:
    with torch.no_grad():
        feats = net.backbone(x)
        return [*feats, *torch.utils._pytree.tree_leaves(net(x))]


def _max_diff(a: list[torch.Tensor], b: list[torch.Tensor]) -> float:
    return max((x - y).abs().max().item() for x, y in zip(a, b, strict=True))


@pytest.fixture(scope="module")
def image():
    return torch.rand(1, 3, 128, 128, generator=torch.Generator().manual_seed(1))


def test_the_multi_gpu_conversion_keeps_every_activation_of_the_paper_network(image):
    """Every batch norm becomes a SyncBatchNorm (timm's ``SyncBatchNormAct`` where the norm carries
    its activation), and in eval mode the backbone's maps and every head's outputs are the same
    numbers; Lightning's ``sync_batchnorm`` (torch's converter) on the same network changes them."""
    net = _paper_network()
    before = _outputs(net, image)
    acts = sum(1 for m in net.modules() if type(m).__name__ == "BatchNormAct2d")
    silu = sum(
        1 for m in net.modules() if type(m).__name__ == "BatchNormAct2d" and isinstance(m.act, nn.SiLU)
    )
    assert (acts, silu) == (48, 32)  # EfficientNet-B0's norms with their activation (identity after a block)

    ours = sync_batchnorm(_paper_network()).eval()
    norms = [m for m in ours.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    assert norms and all(isinstance(m, nn.SyncBatchNorm) for m in norms)
    assert sum(1 for m in norms if type(m).__name__ == "SyncBatchNormAct") == acts
    assert _max_diff(before, _outputs(ours, image)) == 0.0

    lightning = TorchSyncBatchNorm().apply(_paper_network()).eval()
    assert _max_diff(before, _outputs(lightning, image)) > 1.0  # the activations are gone


def test_the_conversion_keeps_frozen_stages_frozen_and_one_layer_per_path(image):
    """With leading stages frozen (``model.backbone.freeze``), the frozen list and the body hold
    the same converted layers: freezing still acts on the layer that runs."""
    net = sync_batchnorm(_paper_network(freeze=2))
    body, frozen = net.backbone.body, net.backbone.frozen
    assert frozen[0][1] is body.bn1 and isinstance(body.bn1, nn.SyncBatchNorm)
    assert frozen[1] is body.blocks[0]
    assert not any(p.requires_grad for p in frozen.parameters())
    net.train()
    assert not body.bn1.training  # the frozen stem keeps its statistics while the rest trains
