"""The claims table on recorded stores whose answers are known, and the verdict rules themselves."""

import numpy as np
import pandas as pd
import pytest

from mtlpose import runs
from mtlpose.record.store import experiment_id
from mtlpose.sweep import report
from mtlpose.sweep.report import stats
from mtlpose.sweep.report.claims import EQUIVALENCE_PCT, RULES, detectable, verdict
from mtlpose.sweep.report.stats import Interval
from tests.helpers.mlflow_runs import child_run as _child

GRID = ("p", "h", "phbs", "pbs", "phs", "phb", "ph", "pb", "ps", "hb", "hs", "hsb")
STRATEGIES = {"ew": 0.9, "dwa": 0.9, "rlw": 1.0, "gradnorm": 1.2}  # EW and DWA best, GradNorm worst
REPLICATED = (
    ("p", "ew"),
    ("h", "ew"),
    ("ph", "ew"),
    ("ph", "gradnorm"),
    ("phbs", "ew"),
    ("phbs", "gradnorm"),
)


def _factor(tasks: str, head: str, s_on_p: float) -> float:
    """The paper's findings as score factors: H helps P, S hurts P and H, P helps H, B does nothing."""
    f = 1.0
    if head == "P":
        f *= (0.7 if "h" in tasks else 1.0) * (s_on_p if "s" in tasks else 1.0)
    else:
        f *= 0.8 * (0.8 if "p" in tasks else 1.0) * (1.3 if "s" in tasks else 1.0)  # single-task H < P
    return f


def _record(client, name: str, s_on_p: float) -> tuple[str, str]:
    """A grid whose per-image scores are a shared image difficulty times each cell's factor, times a
    seed shift of 1 % and per-image noise of 2 % (so every effect above is far outside the noise)."""
    rng = np.random.default_rng(0)
    difficulty = rng.lognormal(-1.5, 0.5, 80)
    exp_id = experiment_id(client, name)
    tags = {"kind": runs.SWEEP_KIND, "sweep_id": name, "grid/weighting": ",".join(STRATEGIES)}
    parent = client.create_run(exp_id, tags=tags).info.run_id
    for tasks in GRID:
        for w, fw in STRATEGIES.items():
            if len(tasks) == 1 and w != "ew":
                continue  # a single-task cell trains once
            for seed in (0, 1) if (tasks, w) in REPLICATED else (0,):
                metrics, per_image = {}, {}
                for head in ("P", "H"):
                    if head.lower() not in tasks:
                        continue
                    strategy = fw if len(tasks) > 1 else 1.0
                    shift = np.exp(rng.normal(0, 0.01))
                    scores = difficulty * _factor(tasks, head, s_on_p) * strategy * shift
                    scores = scores * rng.lognormal(0, 0.02, difficulty.size)
                    per_image[f"{head}/speed"] = scores
                    metrics[f"test/{head}/speed_median"] = float(np.median(scores))
                    metrics[f"test/{head}/speed_iqr"] = 0.1
                _child(client, exp_id, parent, tasks, w, seed, metrics, per_image=per_image)
    return exp_id, parent


def _claims(client, tmp_path, name: str, s_on_p: float) -> pd.DataFrame:
    """The claims.csv of the report of a recorded grid."""
    exp_id, parent = _record(client, name, s_on_p=s_on_p)
    report.build(client, exp_id, parent, tmp_path, log_to_parent=False)
    return pd.read_csv(tmp_path / "claims.csv").set_index("claim")


@pytest.mark.slow
def test_a_grid_that_agrees_with_the_paper_reproduces_its_claims(tmp_path, store):
    claims = _claims(store[1], tmp_path, "agrees", s_on_p=1.3)
    assert len(claims) >= 8 and {"evidence", "effect", "lo", "hi", "verdict"} <= set(claims.columns)
    off = claims[claims.verdict != "reproduced"]
    assert off.empty, off[["effect", "lo", "hi", "verdict"]]
    assert claims.loc["H helps P", "effect"] == pytest.approx(30.0, abs=2.0)  # P x 0.7 with H
    assert claims.loc["S hurts P", "effect"] == pytest.approx(-30.0, abs=2.0)  # P x 1.3 with S
    assert abs(claims.loc["B does not significantly change P", "effect"]) < 2.0
    assert claims.loc["PH with DWA is better than single-task P", "effect"] == pytest.approx(37.0, abs=2.0)
    assert abs(claims.loc["No P model beats PH with DWA by over 10 %", "effect"]) < 2.0  # PHB-DWA ties it
    md = (tmp_path / "report.md").read_text()
    assert "The paper's claims" in md and "12 reproduced, 0 contradicted, 0 inconclusive" in md
    _verdicts_follow_from_the_table(claims)
    margin = claims.rule.isin(["none", "not_better"])
    assert (claims.detectable[margin] > EQUIVALENCE_PCT).all()  # beyond the margin, by the noise
    assert (claims.detectable[~margin] > 0).all() and (claims.detectable < 30).all()
    t3 = pd.read_csv(tmp_path / "table3.csv").set_index("model")
    assert t3.loc["P", "paper_median"] == 0.052 and t3.loc["H", "paper_iqr"] == 0.035


@pytest.mark.slow
def test_a_grid_where_s_helps_p_contradicts_that_claim_alone(tmp_path, store):
    claims = _claims(store[1], tmp_path, "against", s_on_p=0.75)
    assert claims.loc["S hurts P", "verdict"] == "contradicted"
    assert claims.loc["S hurts P", "lo"] > 0  # S makes P better here
    for claim in ("H helps P", "S hurts H", "P helps H (the one task that does)", "B does not help H"):
        assert claims.loc[claim, "verdict"] == "reproduced", claim
    _verdicts_follow_from_the_table(claims)


def _verdicts_follow_from_the_table(claims: pd.DataFrame) -> None:
    """Recomputing each verdict from claims.csv's lo, hi and rule gives the table's."""
    for claim, r in claims.iterrows():
        assert verdict(r.rule, Interval(r.effect, r.lo, r.hi)) == r.verdict, claim


@pytest.mark.parametrize(
    "kind, interval, expected",
    [
        ("better", (5, 1, 9), "reproduced"),
        ("better", (-5, -9, -1), "contradicted"),
        ("better", (1, -3, 5), "inconclusive"),
        ("worse", (-5, -9, -1), "reproduced"),
        ("none", (1, -4, 6), "reproduced"),  # within +-10 %
        ("none", (-3.9, -7.4, -0.6), "reproduced"),  # excludes 0 but within the margin: still equivalent
        ("none", (-5.7, -10.3, -1.3), "inconclusive"),  # neither within +-10 % nor wholly outside
        ("none", (1, -14, 16), "inconclusive"),  # contains 0 but too wide to say "no change"
        ("none", (15, 11, 19), "contradicted"),
        ("none", (-15, -19, -11), "contradicted"),
        ("not_better", (3, -4, 9), "reproduced"),
        ("not_better", (5, 2, 8), "reproduced"),  # a gain, but within the margin
        ("not_better", (12, 5, 19), "inconclusive"),
        ("not_better", (15, 11, 19), "contradicted"),
        ("better", (float("nan"),) * 3, "inconclusive"),
    ],
)
def test_verdict_rules(kind, interval, expected):
    assert verdict(kind, Interval(*interval)) == expected


@pytest.mark.parametrize("kind", sorted(RULES))
def test_each_rule_has_one_outcome_per_interval(kind):
    """No interval is both reproduced and contradicted: sweep lo and hi over a grid and check that
    every verdict is the one its own rule text gives (the outcomes exclude each other)."""
    e = EQUIVALENCE_PCT
    inside = {
        "better": lambda lo, hi: lo > 0,
        "worse": lambda lo, hi: hi < 0,
        "none": lambda lo, hi: -e < lo and hi < e,
        "not_better": lambda lo, hi: hi < e,
        "worse_every": lambda lo, hi: hi < 0,
    }[kind]
    outside = {
        "better": lambda lo, hi: hi < 0,
        "worse": lambda lo, hi: lo > 0,
        "none": lambda lo, hi: lo > e or hi < -e,
        "not_better": lambda lo, hi: lo > e,
        # helps, or equivalent to P alone (an interval that holds 0 within the margin)
        "worse_every": lambda lo, hi: lo > 0 or (hi >= 0 and -e < lo and hi < e),
    }[kind]
    bounds = np.linspace(-25, 25, 51)
    for lo in bounds:
        for hi in bounds[bounds >= lo]:
            assert not (inside(lo, hi) and outside(lo, hi))
            v = verdict(kind, Interval((lo + hi) / 2, lo, hi))
            assert v == (
                "reproduced" if inside(lo, hi) else "contradicted" if outside(lo, hi) else "inconclusive"
            )


@pytest.mark.parametrize("kind", sorted(RULES))
@pytest.mark.parametrize("df", [0, 4])
def test_detectable_effect_is_declared_four_times_in_five(kind, df):
    """Simulated contrasts whose true effect is the detectable one: a log ratio drawn around it with
    the given variance, the variance itself estimated on ``df`` degrees of freedom (as the seed
    spread is), judged by the claim's rule: about 80 % are declared (beyond 0 or the margin)."""
    rng = np.random.default_rng(0)
    var, n = 0.003, 20000
    x = detectable(kind, var, df)
    sign = -1 if kind in ("worse", "worse_every", "none") else 1  # the side the detectable effect is on
    d = -np.log(1 - sign * x / 100)  # its log ratio
    draws = rng.normal(d, np.sqrt(var), n)
    est = var * rng.chisquare(df, n) / df if df else np.full(n, var)
    q = stats.t_quantile(0.975, df)
    declared = 0
    for di, vi in zip(draws, est, strict=True):
        ci = stats.change_interval(di, vi, q)
        declared += verdict(kind, ci) == ("contradicted" if kind in ("none", "not_better") else "reproduced")
    assert declared / n == pytest.approx(0.8, abs=0.03), (kind, df, x)
    # what an inconclusive verdict could see shrinks with the contrast's variance
    assert detectable(kind, var / 4, df) < x
