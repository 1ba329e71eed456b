"""The names a run writes and a report reads (mtlpose.runs): spelled as the MLflow store holds them."""

import math

import pytest

from mtlpose import runs
from mtlpose.tasks.base import FAILURE_ROT_RAD


def test_test_and_reference_keys_per_output_and_domain():
    assert runs.test_key("H") == "test/H/speed_median"
    assert runs.test_key("lightbox/P", "speed_iqr") == "test/lightbox/P/speed_iqr"
    assert runs.bound_keys("P") == ("test/P/speed_median_lo", "test/P/speed_median_hi")
    # the label prior scores labels, so it has no task code: one key per test set
    assert runs.prior_key("H") == runs.prior_key("P") == "prior/speed_median"
    assert runs.prior_key("sunlamp/H") == "prior/sunlamp/speed_median"
    assert runs.untrained_key("sunlamp/H") == "untrained/sunlamp/H/speed_median"
    assert runs.reference_key(runs.PRIOR, "sunlamp/speed_median") == runs.prior_key("sunlamp/P")


def test_an_unknown_reference_kind_is_refused_by_name():
    with pytest.raises(ValueError, match="'prior' or 'untrained', got 'baseline'"):
        runs.reference_key("baseline", "speed_median")


def test_the_failure_value_is_the_tasks_definition():
    assert math.isclose(runs.failure_speed(), FAILURE_ROT_RAD + 1)
