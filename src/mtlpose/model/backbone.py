"""timm feature extractor: any timm model with ``features_only`` and taps at strides 4, 8, 16, 32."""

from __future__ import annotations

import logging
from pathlib import Path

import timm
import torch
from torch import Tensor, nn

__all__ = ["Backbone"]

log = logging.getLogger(__name__)


class Backbone(nn.Module):
    """A timm backbone returning four feature maps (strides 4, 8, 16, 32).

    The paper's network uses ``efficientnet_b0`` (3,595,388 parameters once its 1x1 head conv, pooling
    and classifier are dropped, i.e. SPNv2's ``features[0:8]``). Channels and strides are measured on
    a dummy input rather than read from ``feature_info``, which timm has got wrong for some models.

    Args:
        name: timm model name (``efficientnet_b0``, ``test_efficientnet``, ``mobilenetv3_small_100``...).
        pretrained: False for random initialisation; True to load timm's weights (needs them cached
            locally or a download); or a path to a local checkpoint (a ``state_dict`` of the timm
            model, with or without its classifier).
        out_indices: timm feature indices; (1, 2, 3, 4) are strides 4-32 for most CNN families.

    Shape:
        (B, 3, H, W) -> list of 4 tensors (B, C_i, H / s_i, W / s_i), s = (4, 8, 16, 32).
    """

    def __init__(
        self, name: str, pretrained: bool | str = False, out_indices: tuple[int, ...] = (1, 2, 3, 4)
    ):
        super().__init__()
        from_file = isinstance(pretrained, str | Path) and not isinstance(pretrained, bool)
        self.body = timm.create_model(
            name,
            features_only=True,
            out_indices=tuple(out_indices),
            pretrained=bool(pretrained) and not from_file,
        )
        if from_file:
            state = torch.load(pretrained, map_location="cpu", weights_only=True)
            state = state.get("state_dict", state)
            missing, unexpected = self.body.load_state_dict(state, strict=False)
            log.info("loaded %s: %d missing, %d unused keys", pretrained, len(missing), len(unexpected))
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

    def forward(self, x: Tensor) -> list[Tensor]:
        return self.body(x)
