"""A new strategy is one Python file plus one yaml: composed, swept and trained with no other edit.

The steps are those of docs/extending.md's "Adding a weighting strategy", with its code and yaml
read from the docs (the repository ships no GLS: the docs' example must work as written): write
the class (a :class:`~mtlpose.weighting.base.Weighting` subclass) in an importable module, write
``weighting/<name>.yaml`` with its ``_target_`` and hyper-parameters in a config directory on
Hydra's search path, then run with ``weighting=<name>``.
"""

import re
import textwrap

import mlflow
import pytest
from hydra.utils import instantiate

from mtlpose.paths import ROOT
from mtlpose.training.train import train
from tests.helpers.configs import compose_config, group_options
from tests.weighting import test_contract as contract
from tests.weighting.toy import fit

DOCS = ROOT / "docs" / "extending.md"


def docs_example() -> tuple[str, str]:
    """(the class, the yaml) of docs/extending.md's "Adding a weighting strategy", as written there."""
    text = DOCS.read_text()
    section = text[text.index("## Adding a weighting strategy") : text.index("### A TorchJD weighting")]
    (code,) = re.findall(r"```python\n(.*?)```", section, re.S)
    (yaml,) = re.findall(r"```yaml\n(.*?)```", section, re.S)
    return textwrap.dedent(code), textwrap.dedent(yaml)


STRATEGY, IN_REPO_YAML = docs_example()
# outside the repository, as the docs' last paragraph says: the module's own name as _target_
YAML = IN_REPO_YAML.replace("_target_: mtlpose.weighting.gls.GLS", "_target_: my_strategies.gls.GLS")


def test_the_docs_yaml_names_the_docs_class():
    assert "_target_: mtlpose.weighting.gls.GLS" in IN_REPO_YAML and "class GLS(Weighting)" in STRATEGY
    assert "my_strategies.gls.GLS" in YAML


@pytest.fixture
def new_strategy(tmp_path, monkeypatch):
    """``my_strategies/gls.py`` on ``sys.path`` and ``weighting/gls.yaml`` in an extra config dir."""
    pkg = tmp_path / "code" / "my_strategies"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "gls.py").write_text(STRATEGY)
    conf = tmp_path / "conf"
    (conf / "weighting").mkdir(parents=True)
    (conf / "weighting" / "gls.yaml").write_text(YAML)
    monkeypatch.syspath_prepend(str(tmp_path / "code"))
    return conf


def test_value_new_strategy_is_a_sweep_option(new_strategy):
    """``weighting=glob(*)`` expands over the group's options, which now include the new one."""
    options = group_options("weighting", [f"hydra.searchpath=[file://{new_strategy}]"])
    assert "gls" in options and "ew" in options


@pytest.mark.slow
def test_value_new_strategy_trains(new_strategy, train_config):
    cfg = train_config("weighting=gls", f"hydra.searchpath=[file://{new_strategy}]", "trainer.max_epochs=1")
    assert cfg.weighting._target_ == "my_strategies.gls.GLS"
    metrics = train(cfg)
    assert all(f"test/{c}/speed_median" in metrics for c in ("P", "H"))  # fitted and tested

    client = mlflow.MlflowClient(cfg.tracking.uri)
    (run,) = client.search_runs([client.get_experiment_by_name(cfg.tracking.experiment_name).experiment_id])
    assert run.info.run_name == "ph-gls-s0"
    hist = {
        k: client.get_metric_history(run.info.run_id, k)
        for k in ("weight/P", "weight/H", "train/loss_P", "train/loss_H")
    }
    assert len(hist["weight/P"]) >= 1
    for wp, wh, lp, lh in zip(*hist.values(), strict=True):
        # The logged weights are GLS's: sqrt(L_P L_H) / (2 L_k).
        g = (lp.value * lh.value) ** 0.5
        assert wp.value == pytest.approx(g / (2 * lp.value), rel=1e-4)
        assert wh.value == pytest.approx(g / (2 * lh.value), rel=1e-4)


def test_docs_strategy_meets_the_contract(new_strategy, tmp_path):
    """The docs' class and yaml pass the checks every conf/weighting yaml passes (tests/weighting/
    test_contract.py): three and two tasks train, a resumed run continues exactly, one task gives
    weight 1 and the plain gradient, and the AMP loss scale changes nothing."""

    def compose(name: str, seed: int = 0):
        overrides = [f"+weighting={name}", f"+seed={seed}", f"hydra.searchpath=[file://{new_strategy}]"]
        return instantiate(compose_config(None, overrides).weighting)

    assert type(compose("gls")).__module__ == "my_strategies.gls"
    full = fit(compose("gls"), checkpoint_dir=tmp_path / "ckpt")
    contract.test_contract_trains_three_tasks("gls", lambda name: full)
    contract.test_contract_trains_two_tasks("gls", compose)
    contract.test_contract_resume_from_checkpoint("gls", compose, lambda name: full)
    contract.test_contract_single_task_weight_one("gls", compose)
    contract.test_contract_grad_scale_invariance("gls", compose)
