"""timm feature extractor: a timm model with ``features_only`` and taps at strides 4, 8, 16, 32;
``freeze`` reads the stem and stages by the names of timm's EfficientNet family."""

from __future__ import annotations

import logging

import timm
import torch
from torch import Tensor, nn

from mtlpose.model import weights

__all__ = ["Backbone"]

log = logging.getLogger(__name__)


class Backbone(nn.Module):
    """A timm backbone returning four feature maps (strides 4, 8, 16, 32).

    The paper's network uses ``efficientnet_b0`` (3,595,388 parameters once its 1x1 head conv, pooling
    and classifier are dropped, i.e. SPNv2's ``features[0:8]``). Channels and strides are measured on
    a dummy input rather than read from ``feature_info``, which timm has got wrong for some models.

    Args:
        name: timm model name (``efficientnet_b0``, ``test_efficientnet``, ``mobilenetv3_small_100``...).
        pretrained: False for random initialisation; ``hub`` (or True) for timm's weights from the
            model hub; an offline source of :data:`mtlpose.model.weights.OFFLINE` (``lite0``); or a
            path to a local checkpoint. See :mod:`mtlpose.model.weights`.
        out_indices: timm feature indices; (1, 2, 3, 4) are strides 4-32 for most CNN families.
        freeze: leading stages kept fixed (the stem counts as one): no gradient, batch-norm
            statistics frozen. 0 trains everything. Above 0 the model must have timm's
            EfficientNet layout (``conv_stem``, ``bn1``, ``blocks``: EfficientNet, EfficientNet-Lite,
            MobileNetV2/V3); another family trains with ``freeze=0`` only.

    Attributes:
        weights: where the initial weights came from (``random``, ``hub``, a source or a path).
        mean, std: the input normalisation the weights expect (from timm's pretrained config).

    Shape:
        (B, 3, H, W) -> list of 4 tensors (B, C_i, H / s_i, W / s_i), s = (4, 8, 16, 32).
    """

    def __init__(
        self,
        name: str,
        pretrained: bool | str = False,
        out_indices: tuple[int, ...] = (1, 2, 3, 4),
        freeze: int = 0,
    ):
        super().__init__()
        source = weights.resolve(pretrained)
        self.body = _create(name, out_indices, hub=source == "hub")
        self.weights = "random" if source is None else "hub" if source == "hub" else None
        if self.weights is None:
            self.weights = weights.load_into(self.body, name, source)
        # The input statistics the weights were trained with (ImageNet's, or 0.5/0.5 for TF ports).
        cfg = self.body.pretrained_cfg
        self.mean = tuple(cfg.get("mean", (0.485, 0.456, 0.406)))
        self.std = tuple(cfg.get("std", (0.229, 0.224, 0.225)))
        stages = [nn.ModuleList([self.body.conv_stem, self.body.bn1]), *self.body.blocks] if freeze else []
        if freeze > len(stages):
            raise ValueError(f"model.backbone.freeze={freeze}: {name} has {len(stages)} stages")
        self.frozen = nn.ModuleList(stages[:freeze])
        for p in self.frozen.parameters():
            p.requires_grad_(False)
        was_training = self.body.training
        self.body.eval()
        with torch.no_grad():
            feats = self.body(torch.zeros(1, 3, 64, 64))
        self.body.train(was_training)
        self.channels = [f.shape[1] for f in feats]
        self.strides = [64 // f.shape[-1] for f in feats]
        if self.strides != [4, 8, 16, 32]:
            raise ValueError(
                f"backbone {name} with out_indices {out_indices} gives strides {self.strides}, "
                "expected [4, 8, 16, 32]"
            )

    def train(self, mode: bool = True) -> Backbone:
        super().train(mode)
        self.frozen.eval()  # frozen stages keep the statistics their weights were trained with
        return self

    def forward(self, x: Tensor) -> list[Tensor]:
        return self.body(x)


def _create(name: str, out_indices, *, hub: bool) -> nn.Module:
    try:
        return timm.create_model(name, features_only=True, out_indices=tuple(out_indices), pretrained=hub)
    except (OSError, RuntimeError) as e:  # huggingface_hub raises OSError subclasses when offline
        if not hub:
            raise
        offline = [f"{k} (model.backbone.name={v.arch})" for k, v in weights.OFFLINE.items()]
        raise weights.PretrainedWeightsError(
            f"timm's pretrained weights for {name} cannot be loaded from the model hub ({type(e).__name__}: "
            f"{e}). Without the hub use model.backbone.pretrained=<offline source>: {', '.join(offline)}; "
            "or a local checkpoint path"
        ) from e
