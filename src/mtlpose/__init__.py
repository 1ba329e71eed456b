"""mtlpose: multi-task spacecraft pose estimation, from rendered data to sweep reports."""

from mtlpose import paths as _paths  # noqa: F401  (registers the ``mtlpose.root`` config resolver)

__version__ = "0.1.0"
