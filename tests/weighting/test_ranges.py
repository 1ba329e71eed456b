"""A strategy yaml whose value is out of its range fails at instantiation (before training), naming
the key and the range."""

import re

import pytest
from hydra.utils import instantiate

from tests.helpers.configs import compose_config

CASES = [
    ("dwa", "temperature", -1.0, "> 0"),
    ("dwa", "temperature", 0.0, "> 0"),
    ("db_mtl", "beta_sigma", 1.5, "in [0, 1]"),
    ("db_mtl", "beta_sigma", -0.1, "in [0, 1]"),
    ("db_mtl", "beta", 1.0, "in [0, 1)"),
    ("famo", "lr", 0.0, "> 0"),
    ("famo", "weight_decay", -1e-3, ">= 0"),
    ("gradnorm", "lr", -0.01, "> 0"),
    ("gradnorm", "alpha", -1.0, ">= 0"),
    ("gradnorm", "update_every", 0, ">= 1"),
    ("uw", "param_lr", 0.0, "> 0"),
    ("cagrad", "c", -0.5, ">= 0"),
    ("nash_mtl", "eps", -1.0, ">= 0"),
    ("static", "weights.H", 0.0, "in (0.0, inf)"),
    ("static", "weights.S", -1.0, "in (0.0, inf)"),
]


@pytest.mark.parametrize("name, key, value, span", CASES)
def test_out_of_range_value_names_key_and_range(name, key, value, span):
    cfg = compose_config(None, [f"+weighting={name}", "+seed=0", f"weighting.{key}={value}"])
    with pytest.raises(Exception, match=rf"weighting\.{key} must be {re.escape(span)}, got"):
        instantiate(cfg.weighting)


@pytest.mark.parametrize("name", sorted({c[0] for c in CASES}))
def test_the_shipped_values_are_in_range(name):
    instantiate(compose_config(None, [f"+weighting={name}", "+seed=0"]).weighting)
