"""Deployment: the inference network without the auxiliary heads, exported to ONNX.

The paper's remark: auxiliary tasks (B, S) only shape the shared features during training; at
inference only the pose-producing heads (P and/or H) are needed, so the deployed model drops the
others and their parameters.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor, nn

from mtlpose.model.network import MultiTaskNet, count_params

__all__ = ["InferenceNet", "export_onnx", "inference_net"]

log = logging.getLogger(__name__)


class InferenceNet(nn.Module):
    """Backbone + neck + the kept heads; returns a flat tuple of tensors in ``output_names`` order.

    Shape:
        (B, 3, H, W) image in [0, 1] -> tuple of head outputs (dict outputs flattened by key).
    """

    def __init__(self, net: MultiTaskNet, keep: Sequence[str]):
        super().__init__()
        self.backbone, self.neck = net.backbone, net.neck
        self.heads = nn.ModuleDict({k: net.heads[k] for k in keep})
        self.register_buffer("mean", net.mean.clone(), persistent=False)
        self.register_buffer("std", net.std.clone(), persistent=False)
        self.output_names: list[str] = []

    def forward(self, image: Tensor) -> tuple[Tensor, ...]:
        feats = self.neck(self.backbone((image - self.mean) / self.std))
        outs, names = [], []
        for name, head in self.heads.items():
            y = head(feats)
            if isinstance(y, dict):
                for k in sorted(y):
                    outs.append(y[k])
                    names.append(f"{name}.{k}")
            else:
                outs.append(y)
                names.append(name)
        self.output_names = names
        return tuple(outs)


def inference_net(net: MultiTaskNet, tasks) -> InferenceNet:
    """The deployable network: only the heads of tasks with ``produces_pose``."""
    keep = [t.name for t in tasks if t.produces_pose]
    if not keep:
        raise ValueError("no pose-producing task (P or H) among the tasks: nothing to deploy")
    return InferenceNet(net, keep)


def export_onnx(net: MultiTaskNet, tasks, path: str | Path, image_size: tuple[int, int]) -> int:
    """Export the inference network to ONNX (batch dimension dynamic). Public API, the way to
    deploy a trained network (docs/network.md; tested in ``tests/training/test_export.py``)::

        module, _ = load_run(run_dir)  # mtlpose.training.train.load_run
        export_onnx(module.net, module.tasks, "model.onnx", (96, 96))

    Args:
        net: the trained network; tasks: its tasks; path: output ``.onnx``; image_size: (W, H).

    Returns:
        The inference network's parameter count.
    """
    model = inference_net(net, tasks).eval()
    W, H = image_size
    dummy = torch.zeros(1, 3, H, W)
    with torch.no_grad():
        model(dummy)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(
        model,
        (dummy,),
        str(path),
        input_names=["image"],
        output_names=list(model.output_names),
        dynamic_axes={"image": {0: "batch"}, **{n: {0: "batch"} for n in model.output_names}},
        opset_version=17,
        dynamo=False,
    )
    n = count_params(model)
    log.info("exported %s: %d parameters (heads %s)", path, n, list(model.heads))
    return n
