"""Properties of every gradient-level strategy, in TorchJD's manner, on fixed seeded gradient
matrices (:mod:`tests.weighting.matrices`: T = 2, 3, 4, conflicting ones among them).

Every yaml of ``conf/weighting/`` whose ``_target_`` is a :class:`GradientWeighting` is covered, a
new one automatically; :data:`PROMISES` says what each method promises and must list it:

* permutation: permuting the tasks (the rows of J) permutes the weights. PCGrad promises it only
  in distribution for T > 2 (its orders are drawn per task index); for T = 2 its order does not
  matter, and it holds exactly.
* scaling: every gradient times c > 0. ``invariant``: the weights do not change, the update is
  times c (the method is linear under scaling); ``inverse``: the weights are divided by c and the
  update does not change (Nash-MTL: ``||d||^2 = T`` whatever the gradients' scale).
* non-conflict: the update has a non-negative inner product with every task gradient, for T up to
  ``non_conflict`` tasks (None: not promised). UPGrad, DualProj and MGDA (a projection onto the dual
  cone; the min-norm point of the convex hull) for every T, Nash-MTL for every T (``(G alpha)_k = 1 /
  alpha_k > 0``), PCGrad for two tasks (``<d, g_1> = ||g_1||^2 - <g_1, g_2>^2 / ||g_2||^2``).
  Tolerance: UPGrad's and DualProj's QP is solved on ``G + reg_eps tr(G) I`` (TorchJD's
  ``QuadprogProjector``, ``reg_eps`` 1e-4), whose optimality conditions give ``(J d)_k >= -reg_eps
  tr(G) w_k``, asserted as such: a task whose squared norm is a small share of the trace may see a
  slightly negative product (0.2% of ``||J d||`` where the norms span two decades; ``reg_eps:
  1.0e-8`` in the yaml makes it ~1e-6). The others: TorchJD's tolerance (the negative part of ``J d``
  within 4e-4 of its norm), which covers MGDA's Frank-Wolfe stop.
* reproducibility: a strategy built twice with the same seed gives the same weights, call after
  call (a seeded one: from its own generator; the others are deterministic).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import pytest
import torch
from hydra.utils import instantiate

from tests.helpers.configs import compose_config
from tests.weighting.matrices import CASES, case_id, gradient_strategies, matrix


@functools.cache
def _config(name: str, seed: int):
    return compose_config(None, [f"+weighting={name}", f"+seed={seed}"]).weighting


def compose_strategy(name: str, seed: int = 0):
    """A fresh strategy of ``conf/weighting/<name>.yaml`` (composed once per name and seed)."""
    return instantiate(_config(name, seed))


@dataclass(frozen=True)
class Promise:
    scaling: str  # "invariant" or "inverse"
    non_conflict: int | None = None  # up to this many tasks (0: any), None: not promised
    permutation: int = 0  # exact up to this many tasks (0: any)
    rtol: float = 1e-4  # of the weights: the solvers' accuracy


ANY = 0
PROMISES = {
    "aligned_mtl": Promise("invariant"),
    "cagrad": Promise("invariant", rtol=5e-3),  # SLSQP's ftol is absolute, on an objective ~ c^2
    "dualproj": Promise("invariant", non_conflict=ANY),
    "imtl_g": Promise("invariant"),
    "mgda": Promise("invariant", non_conflict=ANY),
    "nash_mtl": Promise("inverse", non_conflict=ANY),
    "pcgrad": Promise("invariant", non_conflict=2, permutation=2),
    "upgrad": Promise("invariant", non_conflict=ANY),
}
NAMES = gradient_strategies()
ATOL = 1e-5


def weigh(name: str, J: torch.Tensor, seed: int = 0) -> torch.Tensor:
    s = compose_strategy(name, seed=seed)
    s.setup("PHBS"[: J.shape[0]])
    return s.weigh(J, torch.ones(J.shape[0])).double()


def up_to(limit: int, num_tasks: int) -> bool:
    return limit == ANY or num_tasks <= limit


def test_every_gradient_strategy_has_its_promises():
    assert set(NAMES) == set(PROMISES), "add the new strategy's row to PROMISES (see the module docstring)"
    assert {"pcgrad", "upgrad", "mgda", "dualproj"} <= set(NAMES)


@pytest.mark.parametrize("case", CASES, ids=case_id)
@pytest.mark.parametrize("name", NAMES)
def test_permuting_the_tasks_permutes_the_weights(name, case):
    if not up_to(PROMISES[name].permutation, case[0]):
        limit = PROMISES[name].permutation
        pytest.skip(f"{name} promises it only in distribution for more than {limit} tasks")
    J = matrix(*case)
    weights = weigh(name, J)
    for perm in (torch.arange(case[0]).flip(0), torch.roll(torch.arange(case[0]), 1)):
        torch.testing.assert_close(weigh(name, J[perm]), weights[perm], rtol=PROMISES[name].rtol, atol=ATOL)


@pytest.mark.parametrize("case", CASES, ids=case_id)
@pytest.mark.parametrize("name", NAMES)
def test_scaling_the_gradients_scales_the_update_as_promised(name, case):
    J = matrix(*case)
    weights = weigh(name, J)
    for c in (0.25, 8.0):
        scaled = weigh(name, c * J)
        expected = weights if PROMISES[name].scaling == "invariant" else weights / c
        torch.testing.assert_close(scaled, expected, rtol=PROMISES[name].rtol, atol=ATOL / min(c, 1.0))


@pytest.mark.parametrize("case", CASES, ids=case_id)
@pytest.mark.parametrize("name", [n for n in NAMES if PROMISES[n].non_conflict is not None])
def test_the_update_conflicts_with_no_task(name, case):
    if not up_to(PROMISES[name].non_conflict, case[0]):
        pytest.skip(f"{name} promises it for up to {PROMISES[name].non_conflict} tasks")
    J = matrix(*case).double()
    s = compose_strategy(name)
    s.setup("PHBS"[: case[0]])
    weights = s.weigh(J.float(), torch.ones(case[0])).double()
    products = J @ (weights @ J)
    projector = getattr(getattr(s, "inner", None), "projector", None)
    if projector is not None:  # KKT of the QP on G + reg_eps tr(G) I: G w >= -reg_eps tr(G) w
        # (1 + 1e-3) and 1e-6: the weights' float32 rounding on an active constraint's equality
        slack = projector.reg_eps * (J @ J.T).trace() * weights.abs() * (1 + 1e-3)
        assert (products >= -slack - 1e-6 * products.norm()).all(), (products, slack)
    else:
        assert products.clamp(max=0).norm() <= 4e-4 * products.norm(), products


def test_the_matrices_conflict():
    """The promises are tested where they bite: every kind has a pair of conflicting gradients, and
    the plain sum conflicts with a task in some case."""
    for case in CASES:
        J = matrix(*case)
        assert ((J @ J.T) < 0).any(), case
    assert any(((matrix(*c) @ matrix(*c).sum(0)) < 0).any() for c in CASES)


@pytest.mark.parametrize("name", NAMES)
def test_a_strategy_built_twice_with_the_same_seed_weighs_alike(name):
    J = matrix(4, "conflicting")
    a, b = (compose_strategy(name, seed=7) for _ in range(2))
    for s in (a, b):
        s.setup("PHBS")
    for _ in range(3):
        torch.testing.assert_close(a.weigh(J, torch.ones(4)), b.weigh(J, torch.ones(4)), rtol=0, atol=0)


def test_pcgrad_another_seed_draws_other_orders():
    """The seed matters where the order does: four conflicting tasks, some of ten draws differ."""
    J = matrix(4, "conflicting")
    a, b = compose_strategy("pcgrad", seed=0), compose_strategy("pcgrad", seed=1)
    differ = [not torch.equal(a.weigh(J, torch.ones(4)), b.weigh(J, torch.ones(4))) for _ in range(10)]
    assert any(differ)
