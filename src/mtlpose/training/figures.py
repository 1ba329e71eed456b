"""Qualitative figure: one test image, ground truth (top row) against prediction (bottom row)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

__all__ = ["prediction_figure"]


def prediction_figure(module, batch: dict, path: str | Path, index: int = 0) -> Path:
    """Draw image ``index`` of ``batch`` with each task's panels (box, heatmaps, mask, reprojected pose).

    Args:
        module: a :class:`mtlpose.training.module.MTLModule` (e.g. loaded from a checkpoint).
        batch: a collated batch from the test loader (the tasks' targets included for the top row).
        path: output image (``.png``).
        index: which image of the batch.

    Returns:
        ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    module.eval()
    batch = {k: v.to(module.device) for k, v in batch.items()}
    with torch.no_grad():
        _, _, decoded = module.evaluate_batch(batch)
    # what leaves torch (numpy, OpenCV, matplotlib) works on CPU copies, whatever the module's device
    batch = {k: v.detach().cpu() for k, v in batch.items()}
    decoded = {c: {k: v.detach().cpu() for k, v in d.items()} for c, d in decoded.items()}
    image = (batch["image"][index].permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8).copy()
    panels = [("input", image, image)]
    for t in module.tasks:
        panels += t.panels(decoded[t.code], batch, index, image)
    fig, axes = plt.subplots(2, len(panels), figsize=(3 * len(panels), 6), squeeze=False)
    for col, (title, gt, pred) in enumerate(panels):
        for row, img in enumerate((gt, pred)):
            ax = axes[row, col]
            ax.axis("off")
            if img is not None:
                ax.imshow(
                    img, cmap=None if img.ndim == 3 else "magma", vmin=0, vmax=None if img.ndim == 3 else 1
                )
            ax.set_title(f"{title}\n{'ground truth' if row == 0 else 'prediction'}", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
