"""Lightning callbacks the tests add to a run through ``+callbacks.<name>._target_=...``."""

import lightning as L


class CrashAtEpoch(L.Callback):
    """Raise when epoch ``epoch`` starts: a run stopped mid-training, its resume point kept."""

    def __init__(self, epoch: int) -> None:
        self.epoch = epoch

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        if trainer.current_epoch == self.epoch:
            raise RuntimeError(f"stopped at epoch {self.epoch}")


class StopAtFirstStep(L.Callback):
    """Ctrl-C (or SIGTERM, which a sweep job turns into it) during the first training step."""

    def on_train_batch_end(self, *args) -> None:
        raise KeyboardInterrupt("stopped")


class StallInFirstAllocation(L.Callback):
    """A cell too slow for its first SLURM allocation: from epoch ``epoch`` on, the job's first start
    (``SLURM_RESTART_COUNT`` unset or 0) waits for its time limit's signal; a requeued start trains
    at full speed."""

    def __init__(self, epoch: int = 1) -> None:
        self.epoch = epoch

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        import os
        import time

        while trainer.current_epoch >= self.epoch and os.environ.get("SLURM_RESTART_COUNT", "0") == "0":
            time.sleep(0.5)
