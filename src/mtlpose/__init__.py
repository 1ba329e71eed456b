"""mtlpose: multi-task spacecraft pose estimation, from rendered data to sweep reports."""

__version__ = "0.1.0"
