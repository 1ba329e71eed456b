"""The TorchJD adapter (:mod:`mtlpose.weighting.torchjd`), and TorchJD 0.18.0 as a second
independent reference for the gradient-level strategies both have.

For PCGrad, IMTL-G, CAGrad, Aligned-MTL, Nash-MTL, UPGrad, MGDA and DualProj the project's
strategy, composed from its yaml, weighs fixed seeded gradient matrices (:mod:`tests.weighting.
matrices`: T = 2, 3, 4, conflicting ones among them) and its update ``w @ J`` must be TorchJD's
aggregation of the same matrix, within the scale each documents (docs/extending.md, "vs TorchJD"):
TorchJD's weights are on the mean's scale where the project's are on EW's sum (x T), CAGrad's
rescale divides by 1 + c^2, PCGrad draws its orders from the strategy's generator (TorchJD from
torch's: set to the same state), and Nash-MTL's sequence of ECOS programs in TorchJD stops short of
the bargaining solution when the gradients' norms span two decades, where the project's Newton
solve reaches it (asserted on the residual instead).

CAGrad and Nash-MTL of TorchJD need its ``cagrad`` and ``nash-mtl`` extras (cvxpy, clarabel, ecos),
which the project's ``dev`` extra installs; without them those cases skip, saying what to install.
"""

from __future__ import annotations

import importlib.util
import re
import warnings

import pytest
import torch
import torchjd.aggregation as jd
from hydra.utils import instantiate

from mtlpose.weighting.torchjd import TorchJD, weightings
from tests.helpers.configs import compose_config
from tests.weighting.matrices import CASES, case_id, matrix
from tests.weighting.toy import compose_strategy, fit

EXTRAS = 'pip install "torchjd[cagrad,nash-mtl]==0.18.0" (in the dev extra: pip install -e ".[dev]")'


def needs(*modules: str) -> None:
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        pytest.skip(f"TorchJD's reference needs {', '.join(missing)}: {EXTRAS}")


def strategy(name: str, num_tasks: int, seed: int = 0):
    s = compose_strategy(name, seed=seed)
    s.setup("PHBS"[:num_tasks])
    return s


def update(s, J: torch.Tensor) -> torch.Tensor:
    return s.weigh(J, torch.ones(J.shape[0])).double() @ J.double()


# --- the adapter --------------------------------------------------------------------------------


def _compose(name: str, *overrides: str):
    return instantiate(compose_config(None, [f"+weighting={name}", "+seed=0", *overrides]).weighting)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["weighting.method=UPGradWeighting2"], r"weighting\.method must be one of .*UPGradWeighting"),
        (["weighting.method=GradVacWeighting"], r"weighting\.method: .*GradVacWeighting keeps state"),
        (["weighting.method=UPGrad"], r"weighting\.method: .*UPGrad is not a weighting"),
        (["weighting.scale=median"], r"weighting\.scale must be one of mean, sum, got 'median'"),
        (["+weighting.c=0.5"], r"weighting\.c is not an argument of torchjd\.aggregation\.MGDAWeighting"),
        (["weighting.epsilon=-1"], r"weighting\.epsilon must be positive, but got -1"),
        (["weighting.method=FairGradWeighting", "~weighting.epsilon", "~weighting.max_iters"],
         r"weighting\.alpha is required by torchjd\.aggregation\.FairGradWeighting"),
    ],
)  # fmt: skip
def test_a_bad_value_names_its_key(overrides, message):
    with pytest.raises(Exception, match=message):
        _compose("mgda", *overrides)


def test_the_choices_are_torchjd_stateless_weightings():
    choices = weightings()
    assert {"UPGradWeighting", "MGDAWeighting", "DualProjWeighting", "MeanWeighting"} <= set(choices)
    assert not {"GradVacWeighting", "PCDWeighting", "Weighting"} & set(choices)


def test_scale_mean_is_times_t_and_sum_as_is():
    J = matrix(3, "conflicting")
    G = (J @ J.T).double()
    mean = TorchJD(method="MGDAWeighting", scale="mean").weigh(J, torch.ones(3))
    raw = TorchJD(method="MGDAWeighting", scale="sum").weigh(J, torch.ones(3))
    torch.testing.assert_close(mean.double(), 3 * jd.MGDAWeighting()(G), rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(raw.double(), jd.MGDAWeighting()(G), rtol=1e-6, atol=1e-7)
    # a weighting that recovers EW gives weights 1; a matrix weighting (Mean) gets the gradients
    torch.testing.assert_close(TorchJD(method="MeanWeighting", scale="mean").weigh(J, None), torch.ones(3))


def test_a_list_becomes_a_tensor_and_zero_gradients_give_ew():
    s = TorchJD(method="UPGradWeighting", scale="mean", pref_vector=[0.5, 0.25, 0.25])
    expected = torch.tensor([1.5, 0.75, 0.75])  # T x the preference on orthogonal unit gradients
    torch.testing.assert_close(s.weigh(torch.eye(3, 5), None), expected, atol=1e-3, rtol=0)
    torch.testing.assert_close(s.weigh(torch.zeros(3, 5), None), torch.ones(3))
    torch.testing.assert_close(s.weigh(torch.full((3, 5), float("inf")), None), torch.ones(3))


def test_a_seeded_random_weighting_is_reproducible_and_checkpointed():
    """Random's draws come from the strategy's generator: the same seed, the same weights; torch's
    global generator is untouched; the generator's state travels in the state dict."""
    J = matrix(4, "random")
    a, b = (TorchJD(method="RandomWeighting", scale="sum", seed=3) for _ in range(2))
    before = torch.get_rng_state()
    first = [a.weigh(J, None) for _ in range(3)]
    assert torch.equal(torch.get_rng_state(), before)
    b.load_state_dict(a.state_dict())
    torch.testing.assert_close(b.weigh(J, None), a.weigh(J, None))
    c = TorchJD(method="RandomWeighting", scale="sum", seed=3)
    torch.testing.assert_close(torch.stack([c.weigh(J, None) for _ in range(3)]), torch.stack(first))
    assert not torch.allclose(first[0], first[1])


def test_the_shipped_yamls_use_the_adapter():
    for name in ("upgrad", "mgda", "dualproj"):
        assert isinstance(compose_strategy(name), TorchJD)


# --- TorchJD as a second reference --------------------------------------------------------------


def _torchjd(name: str, J: torch.Tensor, s) -> torch.Tensor:
    """TorchJD's aggregation of ``J`` on the project's scale (the relations of the module docstring)."""
    T, J64 = J.shape[0], J.double()
    if name == "pcgrad":  # TorchJD draws its orders from torch's generator: the strategy's state
        with torch.random.fork_rng(devices=[]):
            torch.set_rng_state(s.generator.get_state())
            return jd.PCGrad()(J64)
    if name == "cagrad":
        needs("cvxpy", "clarabel")
        divisor = {0: 1.0, 1: 1.0 + s.c**2, 2: 1.0 + s.c}[s.rescale]
        return T / divisor * jd.CAGrad(c=s.c)(J64)
    aggregator = {
        "imtl_g": jd.IMTLG, "aligned_mtl": jd.AlignedMTL, "upgrad": jd.UPGrad, "mgda": jd.MGDA,
        "dualproj": jd.DualProj,
    }[name]  # fmt: skip
    return T * aggregator()(J64)


@pytest.mark.parametrize("case", CASES, ids=case_id)
@pytest.mark.parametrize("name", ["pcgrad", "imtl_g", "cagrad", "aligned_mtl", "upgrad", "mgda", "dualproj"])
def test_the_update_is_torchjd_on_the_stated_scale(name, case):
    J = matrix(*case)
    s = strategy(name, case[0])
    expected = _torchjd(name, J, s)
    got = update(s, J)
    rtol = 2e-3 if name == "cagrad" else 1e-5  # SLSQP against clarabel: ~5e-4 of the update
    assert (got - expected).norm() <= rtol * expected.norm() + 1e-6, (got, expected)


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_nash_mtl_is_torchjd_where_torchjd_converges(case):
    needs("cvxpy", "ecos")
    J = matrix(*case)
    T, G = J.shape[0], (J @ J.T).double()
    alpha = strategy("nash_mtl", T).weigh(J, torch.ones(T)).double()
    residual = (alpha * (G @ alpha) - 1).abs().max()
    assert residual < 1e-4  # the project's solve reaches alpha (G alpha) = 1
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*not DPP.*")
        theirs = jd.NashMTL(n_tasks=T, max_norm=0.0).weighting(J.double())
    theirs_residual = (theirs * (G @ theirs) - 1).abs().max()
    if theirs_residual < 1e-3:
        torch.testing.assert_close(alpha, theirs, rtol=2e-3, atol=1e-6)
    else:  # TorchJD's programs stopped short (seen only where the norms span two decades)
        assert case[1] == "norms", theirs_residual


# --- a TorchJD weighting the project does not ship, with a yaml alone ---------------------------


def docs_yaml_and_command() -> tuple[str, list[str]]:
    """The yaml and the command line of docs/extending.md's TorchJD example, as written there."""
    from mtlpose.paths import ROOT

    text = (ROOT / "docs" / "extending.md").read_text()
    section = text[text.index("### A TorchJD weighting with a yaml alone") :]
    section = section[: section.index("\n### ", 1)]
    (yaml,) = re.findall(r"```yaml\n(.*?)```", section, re.S)
    (command,) = re.findall(r"```bash\n(.*?)```", section, re.S)
    return yaml, command.split()


def test_docs_torchjd_weighting_trains_from_a_yaml_alone(tmp_path):
    """The docs' yaml under ``<dir>/weighting/`` and the docs' command line's overrides (with
    ``<dir>``): the group lists it, the train config composes with it, and the toy trains a step."""
    from tests.helpers.configs import group_options

    yaml, command = docs_yaml_and_command()
    assert command[0] == "mtlpose-train"
    name = next(a.split("=", 1)[1] for a in command if a.startswith("weighting="))
    (tmp_path / "weighting").mkdir()
    (tmp_path / "weighting" / f"{name}.yaml").write_text(yaml)
    overrides = [a.strip("'").replace("$HOME/my_conf", str(tmp_path)) for a in command[1:]]
    assert f"hydra.searchpath=[file://{tmp_path}]" in overrides
    assert name in group_options("weighting", [f"hydra.searchpath=[file://{tmp_path}]"])
    cfg = compose_config("train", overrides)
    s = instantiate(cfg.weighting)
    shipped = {"UPGradWeighting", "MGDAWeighting", "DualProjWeighting"}
    assert isinstance(s, TorchJD) and s.method not in shipped
    run = fit(s, 3, epochs=1)
    assert run.trainer.global_step >= 1 and torch.isfinite(run.weights).all()
