"""A bare Lightning trainer: what tests of the module's step use instead of a run's trainer."""

import lightning as L


def bare_trainer(**overrides) -> L.Trainer:
    """One epoch, no validation, and none of a run's logger, checkpoints, progress bar or summary:
    the tests that use it are about the module's step, not the run around it."""
    args = dict(
        max_epochs=1,
        limit_val_batches=0,
        num_sanity_val_steps=0,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    return L.Trainer(**{**args, **overrides})
