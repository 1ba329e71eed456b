"""MultiTaskNet: timm backbone -> BiFPN (P2-P7) -> one head per active task."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor, nn

from mtlpose.model import depthwise
from mtlpose.model.backbone import Backbone
from mtlpose.model.bifpn import BiFPN

__all__ = ["MultiTaskNet", "build_network", "count_params", "sync_batchnorm"]


def count_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


class MultiTaskNet(nn.Module):
    """Shared encoder (backbone + neck) and a ``ModuleDict`` of heads keyed by task name.

    Args:
        backbone: feature extractor with four maps at strides 4-32.
        neck: BiFPN producing six maps at strides 4-128.
        heads: task name -> head (takes the six maps).

    Shape:
        (B, 3, H, W) image in [0, 1] (normalised inside) -> {task name: head output}.
    """

    def __init__(
        self, backbone: Backbone, neck: BiFPN, heads: Mapping[str, nn.Module], channels_last: bool = False
    ):
        super().__init__()
        self.channels_last = channels_last
        self.backbone = backbone
        self.neck = neck
        self.heads = nn.ModuleDict(dict(heads))
        # The statistics the backbone's weights expect (ImageNet's for timm, 0.5/0.5 for TF ports).
        self.register_buffer("mean", torch.tensor(backbone.mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(backbone.std).view(1, 3, 1, 1), persistent=False)

    def features(self, image: Tensor) -> list[Tensor]:
        """The six shared maps as the heads read them. Each is an alias node of the neck's output,
        so a gradient taken at them is the heads' alone: inside the neck's last layer a map also
        feeds the next level's, and a gradient at the neck's own outputs would include that path."""
        x = (image - self.mean) / self.std
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return [f.view_as(f) for f in self.neck(self.backbone(x))]

    def forward(self, image: Tensor) -> dict:
        return self.run_heads(self.features(image))

    def run_heads(self, feats: list[Tensor]) -> dict:
        """{task name: head output} of the shared maps :meth:`features` returns."""
        return {name: head(feats) for name, head in self.heads.items()}

    def freeze_unreached(self) -> list[str]:
        """Stop training the parameters that no head's output depends on; returns their names.

        A head that reads only the finest level (the heatmaps) leaves the last BiFPN layer's
        bottom-up path without a gradient: one process would never step those parameters (the
        optimiser skips a parameter without a gradient, weight decay included), but DDP's reducer
        waits for every parameter that requires grad and fails the step. Found by autograd, not by
        reading the heads: one eval-mode forward of the smallest image every level exists for.
        """
        size = self.neck.strides[-1]
        trainable = [(n, p) for n, p in self.named_parameters() if p.requires_grad]
        was_training = self.training
        self.eval()
        try:
            with torch.enable_grad():
                outs = [
                    t
                    for t in torch.utils._pytree.tree_leaves(self(torch.zeros(1, 3, size, size)))
                    if isinstance(t, Tensor) and t.requires_grad
                ]
                grads = torch.autograd.grad(
                    outs,
                    [p for _, p in trainable],
                    grad_outputs=[torch.ones_like(t) for t in outs],
                    allow_unused=True,
                )
        finally:
            self.train(was_training)
        unreached = [n for (n, p), g in zip(trainable, grads, strict=True) if g is None]
        for n, p in trainable:
            if n in unreached:
                p.requires_grad_(False)
        return unreached

    def shared_params(self) -> list[nn.Parameter]:
        """Backbone + neck parameters (shared by every task) that require grad."""
        return [p for m in (self.backbone, self.neck) for p in m.parameters() if p.requires_grad]

    def last_shared_params(self) -> list[nn.Parameter]:
        """The final BiFPN layer's output convs (see :meth:`BiFPN.last_shared_params`)."""
        return [p for p in self.neck.last_shared_params() if p.requires_grad]

    def param_counts(self, codes: Mapping[str, str]) -> dict[str, int]:
        """Parameters per block, as in the paper's Table 2.

        Args:
            codes: task name -> code letter.

        Returns:
            ``backbone`` (timm backbone + BiFPN, the paper's meaning), ``encoder`` (timm part),
            ``bifpn``, one entry per task code, and ``total``.
        """
        out = {
            "encoder": count_params(self.backbone),
            "bifpn": count_params(self.neck),
        }
        out["backbone"] = out["encoder"] + out["bifpn"]
        for name, head in self.heads.items():
            out[codes[name]] = count_params(head)
        out["total"] = count_params(self)
        return out


def build_network(
    tasks: Sequence,
    *,
    backbone: Mapping,
    neck: Mapping,
    bn_momentum: Mapping | None = None,
    channels_last: bool = False,
    fast_depthwise: bool = True,
) -> MultiTaskNet:
    """Build the network for a set of (set-up) tasks.

    Args:
        tasks: :class:`mtlpose.tasks.base.Task` objects, already given their data facts.
        backbone: keyword arguments of :class:`Backbone` (``name``, ``pretrained``, ``freeze``...).
        neck: BiFPN ``width`` and ``depth``.
        bn_momentum: optional ``{neck: m, heads: m}`` overriding the BatchNorm momentum of the
            neck (SPNv2: 0.01) or of the heads (0.003); None keeps those. Short runs need a larger
            one (e.g. 0.1): at 0.003 the running statistics need ~1000 steps to settle.
        channels_last: NHWC memory format for the convolutions (the same function; on a CPU the
            depthwise convolutions of EfficientNet run faster, see ``bench/train_step.py``).
        fast_depthwise: the weight gradient of depthwise convolutions that oneDNN computes slowly
            (5x5 kernels, maps of 2x2 or less) by another route on CPU (:mod:`mtlpose.model.depthwise`):
            the same gradient, a cheaper training step (``bench/depthwise.py``).
    """
    bb = Backbone(**backbone)
    fpn = BiFPN(bb.channels, int(neck["width"]), int(neck["depth"]))
    heads = {t.name: t.build_head(fpn.width, fpn.strides) for t in tasks}
    net = MultiTaskNet(bb, fpn, heads, channels_last=channels_last)
    bn_momentum = bn_momentum or {}
    for part, modules in (("neck", [fpn]), ("heads", list(net.heads.values()))):
        m = bn_momentum.get(part)
        if m is None:
            continue
        for mod in modules:
            for layer in mod.modules():
                if isinstance(layer, nn.BatchNorm2d):
                    layer.momentum = float(m)
    if fast_depthwise:
        depthwise.speed_up(net)
    net = net.to(memory_format=torch.channels_last) if channels_last else net
    net.freeze_unreached()
    return net


def sync_batchnorm(module: nn.Module) -> nn.Module:
    """``module`` with every batch norm synchronised over the data-parallel ranks, activations kept.

    timm's ``BatchNormAct2d`` is a norm and its activation in one module: torch's converter (what
    Lightning's ``sync_batchnorm=True`` runs) rebuilds it as a plain ``SyncBatchNorm`` that never
    applies the activation, and the backbone turns almost linear. timm's converter keeps it. A
    module reachable by two paths (the backbone's frozen stages are also its body's) is converted
    once and the one copy placed on both paths, so freezing still acts on the layer that runs.
    """
    from timm.layers import convert_sync_batchnorm

    done: dict[int, nn.Module] = {}
    for parent in list(module.modules()):
        for name, child in list(parent.named_children()):
            if isinstance(child, nn.modules.batchnorm._BatchNorm):
                if id(child) not in done:
                    done[id(child)] = convert_sync_batchnorm(child)
                setattr(parent, name, done[id(child)])
    if isinstance(module, nn.modules.batchnorm._BatchNorm):
        return convert_sync_batchnorm(module)
    return module
