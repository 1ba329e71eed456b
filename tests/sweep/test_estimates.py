"""The report's interval rule on synthetic per-image scores with a known seed effect.

Each draw is a grid in miniature: 60 test images of shared difficulty; every network (a
configuration x seed) scales them by its configuration's effect and by a seed shift exp(N(0, σ)),
and errs on each image by another 10 % (where two networks err differently). Six calibration
configurations have two seeds, as the quick grid's; A and B are the compared configurations.
"""

import numpy as np
import pandas as pd
import pytest

from mtlpose.sweep.report import stats
from mtlpose.sweep.report.estimates import Estimates, aa_pairs

SIGMA = 0.05  # the seed spread (log median)
N_IMAGES = 60


def _draw(rng, effect: float, seeds: tuple[int, int]):
    difficulty = rng.lognormal(-1.0, 0.6, N_IMAGES)
    rows, images = [], {}

    def network(tasks: str, seed: int, shift: float) -> None:
        run = f"{tasks}-{seed}"
        scores = difficulty * np.exp(shift + rng.normal(0, SIGMA)) * rng.lognormal(0, 0.1, N_IMAGES)
        images[run] = pd.DataFrame({"X/speed": scores})
        rows.append(
            {
                "run_id": run,
                "tasks": tasks,
                "weighting": "ew",
                "seed": seed,
                "single_task": False,
                "status": "FINISHED",
                "stop_after": "",
                "test/X/speed_median": float(np.median(scores)),
            }
        )

    for c in range(6):
        for s in range(2):
            network(f"c{c}", s, 0.0)
    for s in range(seeds[0]):
        network("a", s, 0.0)
    for s in range(seeds[1]):
        network("b", s, -effect)  # B scores lower (better) by ``effect`` on the log scale
    return pd.DataFrame(rows), images


def _declared(effect: float, seeds: tuple[int, int], draws: int = 100) -> float:
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(draws):
        cells, images = _draw(rng, effect, seeds)
        hits += Estimates.of(cells, images, "X").change(("b", "ew"), ("a", "ew")).excludes(0.0)
    return hits / draws


@pytest.fixture(autouse=True)
def fewer_resamples(monkeypatch):
    monkeypatch.setattr(stats, "N_BOOT", 300)  # the rule's level, not the bootstrap's precision


@pytest.mark.slow
def test_no_effect_is_declared_at_most_5_percent_of_the_time():
    assert _declared(0.0, (1, 1)) <= 0.05  # one seed a side, as most cells of the grid
    assert _declared(0.0, (5, 5)) <= 0.05


@pytest.mark.slow
def test_an_effect_of_twice_the_seed_spread_is_declared_4_times_in_5_with_enough_seeds():
    """With ten seeds a side, 2σ is declared >= 80 % of the time; with one seed a side the same rule
    needs about 7σ (the price of a single seed, which the README states)."""
    assert _declared(2 * SIGMA, (10, 10)) >= 0.8
    assert _declared(7 * SIGMA, (1, 1)) >= 0.8
    assert _declared(2 * SIGMA, (1, 1)) < 0.5


@pytest.mark.slow
def test_aa_pairs_of_identical_configurations_are_rarely_declared():
    rng = np.random.default_rng(3)
    declared = []
    for _ in range(40):
        cells, images = _draw(rng, 0.0, (1, 1))
        aa = aa_pairs(cells, images, ["X"])
        assert len(aa) == 6 and set(aa.seed_b) == {1}
        declared += list(aa.declared)
    assert np.mean(declared) <= 0.05


def test_the_seed_spread_is_the_pooled_variance_less_the_paired_part():
    s = stats.SeedSpread([[1.0, np.e], [np.e, 1.0]], interaction=[0.1, 0.3])
    assert s.df == 2 and s.pooled == pytest.approx(0.5) and s.interaction == pytest.approx(0.2)
    assert s.var == pytest.approx(0.3)
    assert stats.SeedSpread([[1.0], [2.0]]).df == 0  # no replicate: no seed term, normal quantile
    assert stats.SeedSpread([]).quantile() == pytest.approx(1.959964, abs=1e-5)
