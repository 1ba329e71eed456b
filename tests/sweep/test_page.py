"""The report's Markdown tables: ``DataFrame.to_markdown`` gives what the hand-written table did."""

import numpy as np
import pandas as pd

from mtlpose.sweep.report import page


def _hand_written(df: pd.DataFrame, floatfmt: str = ".4f") -> str:
    """The table the report wrote before it used ``to_markdown`` (the reference)."""
    if df.empty:
        return "_none_\n"
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in df.iterrows():
        cells = [format(v, floatfmt) if isinstance(v, float) else str(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def test_markdown_tables_are_as_the_hand_written_ones():
    df = pd.DataFrame(
        {
            "median [95 % CI]": ["0.183 [0.051, 0.652]", "", " padded "],
            "x": [1.5, np.nan, -3.25],
            "seeds": [1, 2, 3],
            "declared": [True, False, True],
            "wall_s": np.array([21.25, 0.0, 18.75]),
        }
    )
    for fmt in (".4f", ".1f"):
        assert page.md(df, fmt) == _hand_written(df, fmt)
    assert page.md(df.iloc[:0]) == _hand_written(df.iloc[:0]) == "_none_\n"


def test_intervals_and_blanks():
    assert page.with_interval(0.1234, 0.1, 0.2) == "0.123 [0.100, 0.200]"
    assert page.with_interval(0.1234, float("nan"), 0.2) == "0.123"
    assert page.with_interval(float("nan"), 0.1, 0.2) == ""
    assert page.blank(float("nan"), ".3f") == "" and page.blank(np.float64(2.0), ".0f") == "2"
