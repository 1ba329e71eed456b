"""TorchJD's weightings as gradient-level strategies: one adapter, one yaml per method.

`TorchJD <https://torchjd.org>`_ (Quinton & Rey, "Jacobian descent for multi-objective
optimization", 2024) implements the aggregators of the literature, each as a ``Weighting`` that
maps the (T, T) Gramian ``G = J J^T`` of the task gradients (or the (T, P) matrix ``J`` itself) to
the weights ``w`` of the update ``d = w @ J``. :class:`TorchJD` names one of them and its arguments
and hands it the shared gradients' Gramian each step, so that a yaml alone adds a strategy::

    _target_: mtlpose.weighting.torchjd.TorchJD
    method: UPGradWeighting        # a class of torchjd.aggregation
    scale: mean                    # TorchJD's weights are those of the mean: x T here
    # ... the class's own arguments, e.g. pref_vector: [0.5, 0.25, 0.25]

Scale: the project's is EW's sum (a strategy that recovers EW gives weights 1). Most of TorchJD's
weightings are on the mean's scale instead (UPGrad, DualProj, Aligned-MTL with their default
preference vector 1/T, MGDA's and IMTL-G's weights on the simplex, Mean): ``scale: mean`` multiplies
their weights by T. ``scale: sum`` keeps weights that are already on the sum's (PCGrad, Sum) or on
no such scale (FairGrad, Nash-MTL's system on the raw Gramian). The conversion is exact for the
projection methods: the projection onto the dual cone is positively homogeneous, so UPGrad with
``pref_vector`` 1 (TorchJD's sum) is T times UPGrad with 1/T.

Only stateless weightings are taken: the state of TorchJD's ``Stateful`` ones (GradVac, PCD,
CR-MOGM, ExcessMTL, MoDo, SDMGrad) lives in plain attributes that no checkpoint holds, so a resumed
run would restart it. A weighting that draws random numbers from torch's generator (PCGrad's
orders, Random's weights) gets ``seed``: every call then draws from the strategy's own seeded
generator, checkpointed and alike on every rank, and torch's global one is left untouched.

Arguments that are lists in the yaml (``pref_vector``) become float64 tensors; an argument that is an
object (``projector``) is given as a nested ``_target_``, which Hydra instantiates.
"""

from __future__ import annotations

import inspect
import typing
from collections.abc import Sequence

import torch
import torchjd
import torchjd.aggregation
from torch import Tensor
from torchjd.linalg import Matrix, PSDMatrix

from mtlpose.weighting.base import GradientWeighting, gram

__all__ = ["TorchJD", "weightings"]

SCALES = ("mean", "sum")


def _input(cls: type) -> type | None:
    """``PSDMatrix`` (a Gramian weighting), ``Matrix`` (a weighting of J itself) or None (generic)."""
    for klass in cls.__mro__:
        for base in getattr(klass, "__orig_bases__", ()):
            if typing.get_origin(base) is torchjd.aggregation.Weighting:
                (arg,) = typing.get_args(base)
                return arg if arg in (PSDMatrix, Matrix) else None
    return None


def weightings() -> dict[str, type]:
    """The stateless weightings of ``torchjd.aggregation`` by class name: what ``method`` may name."""
    out = {}
    for name in torchjd.aggregation.__all__:
        cls = getattr(torchjd.aggregation, name)
        if (
            isinstance(cls, type)
            and issubclass(cls, torchjd.aggregation.Weighting)
            and not inspect.isabstract(cls)
            and not issubclass(cls, torchjd.Stateful)
            and _input(cls) is not None
        ):
            out[name] = cls
    return out


def _tensor_if_list(value):
    """A yaml list (``pref_vector``) as a float64 tensor, the dtype of the Gramian; others as they are."""
    if isinstance(value, Sequence) and not isinstance(value, str):
        return torch.tensor(list(value), dtype=torch.float64)
    return value


def _build(method: str, options: dict) -> torchjd.aggregation.Weighting:
    """The weighting ``method`` built with ``options``; errors name the yaml's key."""
    choices = weightings()
    cls = getattr(torchjd.aggregation, method, None) if isinstance(method, str) else None
    if cls is not None and method not in choices and isinstance(cls, type):
        why = (
            "keeps state between steps that no checkpoint holds (torchjd.Stateful)"
            if issubclass(cls, torchjd.Stateful)
            else "is not a weighting of a Gramian or of the gradients"
        )
        raise ValueError(
            f"weighting.method: torchjd.aggregation.{method} {why}; the stateless weightings: "
            f"{', '.join(sorted(choices))}"
        )
    if cls is None:
        raise ValueError(
            f"weighting.method must be one of torchjd.aggregation's stateless weightings "
            f"({', '.join(sorted(choices))}), got {method!r}"
        )
    params = inspect.signature(cls).parameters
    for key in options:
        if key not in params:
            raise ValueError(
                f"weighting.{key} is not an argument of torchjd.aggregation.{method} "
                f"(its arguments: {', '.join(params) or 'none'})"
            )
    for key, p in params.items():
        if p.default is inspect.Parameter.empty and key not in options:
            raise ValueError(f"weighting.{key} is required by torchjd.aggregation.{method}")
    options = {k: _tensor_if_list(v) for k, v in options.items()}
    try:
        return cls(**options)
    except ValueError as e:  # TorchJD's range checks: "<argument> must be ..., but got ..."
        message = str(e)
        if message.split(" ", 1)[0] in options:
            raise ValueError(f"weighting.{message}") from e
        raise ValueError(f"weighting ({method}): {message}") from e


class TorchJD(GradientWeighting):
    """A TorchJD weighting of the shared gradients; heads get their own unweighted gradients.

    Scale: EW's sum. TorchJD's weights times T with ``scale: mean``, as they are with ``sum``; see the
    module docstring. Weights 1 when every gradient is zero or one is not finite (an AMP overflow
    step, which the scaler skips). Cost: T backward passes plus TorchJD's solve on the T x T Gramian
    (float64, on the CPU); a weighting of the matrix itself gets the (T, P) gradients.

    Args:
        method: the class's name in ``torchjd.aggregation`` (``UPGradWeighting``, ...).
        scale: ``mean`` or ``sum``: the scale of that class's weights.
        seed: seeds the generator the weighting draws from (for the random ones); None: none.
        **options: the class's own arguments.
    """

    def __init__(self, *, method: str, scale: str, seed: int | None = None, **options) -> None:
        super().__init__()
        if scale not in SCALES:
            raise ValueError(f"weighting.scale must be one of {', '.join(SCALES)}, got {scale!r}")
        self.method, self.scale, self.seed = method, scale, seed
        self.inner = _build(method, options)
        self.gramian = _input(type(self.inner)) is PSDMatrix
        self.generator = None if seed is None else torch.Generator().manual_seed(seed)

    def _call(self, stat: Tensor) -> Tensor:
        if self.generator is None:
            return self.inner(stat)
        devices = [stat.device] if stat.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            torch.set_rng_state(self.generator.get_state())
            if devices:
                torch.cuda.manual_seed(int(torch.randint(2**62, (), generator=self.generator)))
            weights = self.inner(stat)
            self.generator.set_state(torch.get_rng_state())
        return weights

    def weigh(self, grads: Tensor, losses: Tensor) -> Tensor:
        g = gram(grads)
        num = g.shape[0]
        if not torch.isfinite(g).all() or not g.diagonal().any():
            return torch.ones(num)
        weights = self._call(g if self.gramian else grads).detach().double().cpu()
        if self.scale == "mean":
            weights = weights * num
        return weights.float()

    def get_extra_state(self) -> dict:
        return {} if self.generator is None else {"generator": self.generator.get_state()}

    def set_extra_state(self, state: dict) -> None:
        if self.generator is not None and "generator" in state:
            self.generator.set_state(state["generator"])
