"""Config overrides shared by tests that train: timm's tiny test backbone, random init, a narrow neck."""

from tests.helpers.stores import empty_store

TINY_MODEL = [
    "model.backbone.name=test_efficientnet",
    "model.backbone.pretrained=false",
    "model.backbone.freeze=0",
    "model.neck.width=16",
    "model.neck.depth=1",
    "image_size=64",
]


def train_overrides(root, out, db, *extra):
    """One tiny quick-profile training on ``root`` into ``out``, tracked in a new sqlite store ``db``."""
    return [
        f"data.root={root}",
        f"paths.output_dir={out}",
        f"tracking.uri={empty_store(db)}",
        "experiment=quick",
        *TINY_MODEL,
        "trainer.max_epochs=1",
        "trainer.check_val_every_n_epoch=1",  # the quick profile validates every third epoch
        "trainer.limit_train_batches=2",
        "data.batch_size=4",
        "trainer.log_every_n_steps=1",
        *extra,
    ]
