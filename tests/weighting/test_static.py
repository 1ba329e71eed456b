"""Static: fixed weights per task code, used as given; its defaults are EW."""

import pytest
import torch
from hydra.utils import instantiate

from tests.helpers.configs import compose_config
from tests.weighting.toy import compose_strategy, fit


def _static(*overrides):
    return instantiate(compose_config(None, ["+weighting=static", "+seed=0", *overrides]).weighting)


def test_with_its_defaults_it_trains_exactly_ews_network():
    ew, static = fit(compose_strategy("ew")), fit(compose_strategy("static"))
    assert torch.equal(static.weights, torch.ones_like(static.weights))
    a, b = ew.state(), static.state()
    net = [k for k in a if k.startswith("net.")]
    assert net and all(torch.equal(a[k], b[k]) for k in net)


def test_its_weights_scale_each_loss_as_given_not_normalised():
    w = _static("weighting.weights.H=0.25", "weighting.weights.S=4")
    w.setup(["P", "H", "S"])
    losses = torch.tensor([1.0, 2.0, 3.0], requires_grad=True)
    seen = []
    got = w.backward(losses, type("Ctx", (), {"backward": staticmethod(lambda loss: seen.append(loss))})())
    assert got.tolist() == [1.0, 0.25, 4.0]
    assert seen[0].item() == pytest.approx(1.0 + 0.5 + 12.0)
    w.setup(["P", "B"])  # a code the cell does not train is ignored; one not given weighs 1
    assert w.w.tolist() == [1.0, 1.0]


def test_a_twin_without_its_cells_run_is_refused_naming_the_key():
    with pytest.raises(Exception, match=r"weighting\.of=rlw.*weighting\.source names no such run"):
        _static("weighting.of=rlw")
    _static("weighting.of=rlw", "weighting.source=abc")


def test_a_misspelt_code_is_refused_by_hydra_naming_it():
    with pytest.raises(Exception, match=r"weighting\.weights\.X"):
        compose_config(None, ["+weighting=static", "+seed=0", "weighting.weights.X=2"])
