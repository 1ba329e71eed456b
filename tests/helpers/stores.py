"""Empty MLflow stores for tests: copies of one sqlite store migrated once a process.

MLflow migrates a new sqlite database on first open (~2 s of CPU); a test that only needs an empty
store takes a copy instead. Creating and migrating a store, jobs racing on one, is what
``tests/sweep/test_interrupt.py::test_four_jobs_open_a_new_store_at_once`` tests.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

_template: Path | None = None


def empty_store(db: str | Path) -> str:
    """The URI of an empty, migrated sqlite store at ``db`` (a database file path; kept if it exists)."""
    global _template
    if _template is None:
        from mtlpose.record import store

        folder = Path(tempfile.mkdtemp(prefix="mtlpose-store-"))
        atexit.register(shutil.rmtree, folder, ignore_errors=True)
        store.client_for(f"sqlite:///{folder / 'mlflow.db'}").search_experiments()
        _template = folder / "mlflow.db"
    db = Path(db)
    if not db.exists():
        db.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(_template, db)
    return f"sqlite:///{db}"
