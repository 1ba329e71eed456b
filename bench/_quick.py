"""The benchmarks' ``--quick``: one short round at a small size. The test suite runs every benchmark
so (tests/test_bench.py), which keeps each one running to its end; quick numbers measure little."""

from __future__ import annotations

import argparse

HELP = "one short round at a small size: checks that the benchmark runs (its numbers measure little)"


def parse(ap: argparse.ArgumentParser, argv: list[str] | None = None, **quick) -> argparse.Namespace:
    """``ap``'s arguments with ``--quick`` added: given, ``quick`` (option dest -> value) replaces the
    defaults, and options on the command line still win."""
    ap.add_argument("--quick", action="store_true", help=HELP)
    if ap.parse_known_args(argv)[0].quick:
        ap.set_defaults(**quick)
    return ap.parse_args(argv)
