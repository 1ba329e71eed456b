"""Every benchmark of bench/ runs to its end in its quick mode (one short round at a small size, as
``make bench`` runs it in full) and prints its table: a row per strategy or case, each with a
positive finite ratio. The ratios' values are not checked: a benchmark measures side by side in one
run, and one round on a shared machine measures little.

The quick runs of weighting, depthwise and train_step (about 50 s together on a loaded 2-core machine,
~8 s of each the imports) are in the quick tier; render, gradnorm_step and step_levers (another ~45
s) are marked slow and run in the full suite."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import pytest

from mtlpose.paths import ROOT

BENCH = ROOT / "bench"
NUMBER = r"(-?[0-9.]+(?:e[-+]?[0-9]+)?|nan|inf)"


def quick(name: str) -> str:
    """The stdout of ``bench/<name>.py --quick``, which must exit 0."""
    out = subprocess.run(
        [sys.executable, str(BENCH / f"{name}.py"), "--quick"],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def ratio(value) -> float:
    value = float(value)
    assert math.isfinite(value) and value > 0, value
    return value


def json_rows(stdout: str) -> list[dict]:
    """The rows a step benchmark prints as its last line."""
    return json.loads(stdout.strip().splitlines()[-1])


def test_every_benchmark_has_a_test():
    """A benchmark added to bench/ (what ``make bench`` runs) gets its quick run here too."""
    scripts = {p.stem for p in BENCH.glob("[!_]*.py")}
    tested = {n.removeprefix("test_quick_") for n in globals() if n.startswith("test_quick_")}
    assert scripts == tested


def test_quick_weighting():
    stdout = quick("weighting")
    rows = {}
    for line in stdout.splitlines():
        m = re.fullmatch(
            rf"\| (\w+) \| (loss|gradient) \| (\d+) \| {NUMBER} \| {NUMBER} \| {NUMBER} \|.*\|", line
        )
        if m:
            rows[m[1]] = m.groups()[1:]
    assert sorted(rows) == sorted(p.stem for p in (ROOT / "conf" / "weighting").glob("*.yaml"))
    for family, passes, ms, x_ew, x_cpu in rows.values():
        ratio(ms), ratio(x_ew), ratio(x_cpu)
        # the family is the measured number of backward passes through the last shared layer
        assert (family == "gradient") == (int(passes) > 1) and int(passes) >= 1
    assert rows["ew"][:2] == ("loss", "1") and rows["uw"][0] == "loss"
    assert rows["pcgrad"][:2] == ("gradient", "4")  # one pass a task (P, H, B, S)
    assert rows["gradnorm"][0] == "gradient"  # its norms' passes, after its first epoch


def test_quick_depthwise():
    stdout = quick("depthwise")
    shapes = re.findall(
        rf"ch \d+x\d+ k\d s\d: oneDNN +{NUMBER} +_weight_grad_\w+ +{NUMBER} +{NUMBER}x", stdout
    )
    assert len(shapes) == 6
    for row in shapes:
        [ratio(v) for v in row]
    (step,) = re.findall(
        rf"fast_depthwise=false {NUMBER} s +fast_depthwise=true {NUMBER} s +{NUMBER}x", stdout
    )
    [ratio(v) for v in step]


@pytest.mark.slow
def test_quick_gradnorm_step():
    rows = json_rows(quick("gradnorm_step"))
    assert [r["variant"] for r in rows][0] == "EW" and len(rows) == 4
    assert rows[0]["x_ew"] == 1.0 and all(ratio(r["x_ew"]) and ratio(r["step_s"]) for r in rows)


@pytest.mark.slow
def test_quick_step_levers():
    rows = json_rows(quick("step_levers"))
    cases = {(r["channels_last"], r["freeze"], r["fused"]) for r in rows}
    assert len(rows) == len(cases) == 8  # layout x freeze (0, 4) x AdamW
    assert rows[0]["x_ref"] == 1.0 and all(ratio(r["x_ref"]) and ratio(r["step_s"]) for r in rows)


def test_quick_train_step():
    res = json.loads(quick("train_step"))
    ratio(res["ratio_loader_over_memory"])
    assert ratio(res["step_s_memory"]) and ratio(res["step_s_loader"])
    assert 0 <= res["loader_wait_fraction"] < 1 and res["steps_timed"] == 2


@pytest.mark.slow
def test_quick_render():
    stdout = quick("render")
    rows = re.findall(rf"^(\d+ -> 512, .+?) +(\d+) +{NUMBER} +{NUMBER}$", stdout, re.M)
    assert len(rows) == 11 and len({r[0] for r in rows}) == 11
    for _, _, per_image, per_min in rows:
        ratio(per_image), ratio(per_min)
    ratios = re.findall(rf"^(pipeline .+?|two shards .+?) *: {NUMBER}x?$", stdout, re.M)
    assert len(ratios) == 6
    for _, value in ratios:
        ratio(value)
