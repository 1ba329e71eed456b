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
