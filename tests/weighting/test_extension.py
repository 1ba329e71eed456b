"""A new strategy is one Python file plus one yaml: composed, swept and trained with no other edit.

The steps are those of the README's "add a weighting strategy": write the class (a
:class:`~mtlpose.weighting.base.Weighting` subclass) in an importable module, write
``weighting/<name>.yaml`` with its ``_target_`` and hyper-parameters in a config directory on
Hydra's search path, then run with ``weighting=<name>``.
"""

import textwrap

import mlflow
import pytest

from mtlpose.training.train import train
from tests.helpers.configs import group_options

STRATEGY = '''
"""GLS: geometric loss strategy (Chennupati et al., CVPR Workshops 2019), loss = (prod_k L_k)^(1/T)."""

import torch

from mtlpose.weighting.base import Weighting


class GLS(Weighting):
    """Scale: effective weight (prod L)^(1/T) / (T L_k) on grad L_k; one task gives L (weight 1)."""

    def __init__(self, *, eps: float) -> None:
        super().__init__()
        self.eps = eps

    def backward(self, losses, ctx):
        logs = torch.log(losses.clamp_min(self.eps))
        ctx.backward(torch.exp(logs.mean()))
        return (torch.exp(logs.mean()) / (len(losses) * losses.clamp_min(self.eps))).detach()
'''

YAML = """
# GLS (Chennupati et al. 2019): geometric mean of the task losses.
_target_: my_strategies.gls.GLS
eps: 1.0e-8
"""


@pytest.fixture
def new_strategy(tmp_path, monkeypatch):
    """``my_strategies/gls.py`` on ``sys.path`` and ``weighting/gls.yaml`` in an extra config dir."""
    pkg = tmp_path / "code" / "my_strategies"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "gls.py").write_text(textwrap.dedent(STRATEGY))
    conf = tmp_path / "conf"
    (conf / "weighting").mkdir(parents=True)
    (conf / "weighting" / "gls.yaml").write_text(textwrap.dedent(YAML))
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
