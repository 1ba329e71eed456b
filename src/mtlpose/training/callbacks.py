"""Lightning callbacks of a training run."""

from __future__ import annotations

import csv
from pathlib import Path

import lightning as L

__all__ = ["EpochCurve"]


class EpochCurve(L.Callback):
    """Append the epoch's logged scalars (train epoch means, validation summaries) to a CSV.

    One row per epoch, columns fixed by the first epoch; a resumed run appends to the same file.

    Args:
        path: CSV file (created with its parent folder).
        prefixes: logged keys kept, by prefix.
    """

    def __init__(
        self, path: str | Path, prefixes: tuple[str, ...] = ("val/", "train/loss_", "weight/")
    ) -> None:
        self.path = Path(path)
        self.prefixes = prefixes

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or not trainer.is_global_zero:
            return
        row = {"epoch": trainer.current_epoch}
        for k, v in sorted(trainer.callback_metrics.items()):
            if k.startswith(self.prefixes) and (
                not k.startswith(("train/", "weight/")) or k.endswith("_epoch")
            ):
                row[k] = float(v)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.is_file()
        fields = list(row) if new else next(csv.reader(self.path.open()))
        with self.path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)
