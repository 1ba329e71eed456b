"""Independent implementations of the strategies, for the reference test.

Each reference replays a recorded toy fit (:mod:`tests.weighting.toy`): given the network's
parameters before a step and the step's batch, it computes the gradients the method writes (shared
trunk and heads) and its weights, keeping its own state from step to step and epoch to epoch.

* EW, DWA, RLW, UW, GradNorm, CAGrad, IMTL-G, PCGrad: LibMTL 1.1.5 (PyPI, a dev dependency), its
  weighting classes driven as its trainer drives them (``epoch``, ``train_loss_buffer``, the model
  optimiser stepping the method's parameters). Its package ``__init__`` imports
  ``torchvision.models.utils`` (gone since torchvision 0.13), so its weighting modules are loaded
  alone. Where a random draw is part of the method (RLW's weights, PCGrad's projection order), the
  reference draws from a generator seeded as the strategy's: the source of randomness is not the
  method.
* Nash-MTL, DB-MTL, FAMO, Aligned-MTL (not in LibMTL 1.1.5): the authors' equations in float64,
  on a float64 copy of the network, written from the papers and the official code, not from the
  project's strategies.
* UPGrad, DualProj, MGDA (the project's strategies are TorchJD's): the papers' equations in
  float64, solved with scipy and numpy, not with TorchJD. The two projections solve the dual
  problem of the Jacobian-descent paper (Proposition 1) on the Gramian TorchJD's solver sees (divided
  by its trace, plus 1e-4 I: its ``QuadprogProjector`` as the yamls set it, part of the method);
  MGDA is Sener & Koltun's Frank-Wolfe (their Algorithms 1 and 2) with TorchJD's stopping values.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import sys
import types
from collections.abc import Sequence

import numpy as np
import torch
from scipy.optimize import fsolve, lsq_linear
from torch import Tensor, nn


def libmtl(name: str) -> type:
    """LibMTL's weighting class ``name`` (its modules imported without the package ``__init__``)."""
    if "LibMTL" not in sys.modules:
        root = importlib.util.find_spec("LibMTL").submodule_search_locations[0]
        for pkg, path in (("LibMTL", root), ("LibMTL.weighting", f"{root}/weighting")):
            stub = types.ModuleType(pkg)
            stub.__path__ = [path]
            sys.modules[pkg] = stub
    return getattr(importlib.import_module(f"LibMTL.weighting.{name}"), name)


class Reference:
    """One strategy's reference. :meth:`step` gets ``forward`` (the step's task losses, a new graph
    each call, on the network whose ``.grad`` is cleared) and the step's epoch; it writes the
    gradients into the network and returns the (T,) weights. :meth:`epoch_end` gets the epoch's
    mean losses (as a trainer records them)."""

    factor = 1.0  # the project's documented scale of the shared update and weights (T: EW's sum)
    weights_comparable = True  # the returned weights mean what the strategy's logged ones mean

    def __init__(self, net: nn.Module, num_tasks: int) -> None:
        self.net, self.num_tasks = net, num_tasks
        self.epoch_means: list[Tensor] = []

    def shared(self) -> list[nn.Parameter]:
        return list(self.net.trunk.parameters())

    def step(self, forward, epoch: int) -> Tensor:
        raise NotImplementedError

    def epoch_end(self, mean_losses: Tensor) -> None:
        self.epoch_means.append(mean_losses.detach().double())

    def after_step(self, recompute) -> None:
        """After the optimiser step: ``recompute()`` gives the step's losses with the new parameters."""


class LibMTLReference(Reference):
    """A LibMTL weighting class bound to the toy network, driven as LibMTL's trainer drives it."""

    name = ""
    kwargs: dict = {}

    def __init__(self, net: nn.Module, num_tasks: int) -> None:
        super().__init__(net, num_tasks)
        ref = self

        class Bound(libmtl(self.name)):
            def __init__(self) -> None:
                super().__init__()
                self.task_num, self.device, self.rep_grad, self.epoch = (
                    num_tasks,
                    torch.device("cpu"),
                    False,
                    0,
                )
                self.init_param()

            def get_share_params(self):
                return ref.share_params()

            def zero_grad_share_params(self):
                for p in ref.share_params():
                    if p.grad is not None:
                        p.grad.zero_()

        self.method = Bound()

    def share_params(self) -> list[nn.Parameter]:
        return self.shared()

    def step(self, forward, epoch):
        losses = forward()
        self.method.epoch = epoch
        if self.epoch_means:
            self.method.train_loss_buffer = torch.stack(self.epoch_means, dim=1).numpy()
        w = self.method.backward(torch.stack(list(losses)), **self.kwargs)
        return torch.as_tensor(np.asarray(w), dtype=torch.float64)


class EWRef(LibMTLReference):
    name = "EW"


class StaticRef(Reference):
    """Fixed weights (the yaml's, every code 1 by default): ``sum_k w_k L_k``, one backward pass;
    the weights read from ``conf/weighting/static.yaml`` itself, not from the strategy."""

    def __init__(self, net: nn.Module, num_tasks: int) -> None:
        super().__init__(net, num_tasks)
        from omegaconf import OmegaConf

        from mtlpose.paths import CONF

        given = OmegaConf.load(CONF / "weighting" / "static.yaml").weights
        self.w = torch.tensor([float(given.get(c, 1.0)) for c in "PHBS"[:num_tasks]], dtype=torch.float64)

    def step(self, forward, epoch):
        losses = torch.stack(list(forward()))
        (self.w.to(losses) * losses).sum().backward()
        return self.w


class DWARef(LibMTLReference):
    name, kwargs = "DWA", {"T": 2.0}


class RLWRef(LibMTLReference):
    """RLW's Normal draw from torch's global generator, set to a generator seeded as the strategy's."""

    name, kwargs = "RLW", {"dist": "Normal"}

    def __init__(self, net, num_tasks, seed: int = 0) -> None:
        super().__init__(net, num_tasks)
        self.gen = torch.Generator().manual_seed(seed)

    def step(self, forward, epoch):
        saved = torch.get_rng_state()
        torch.set_rng_state(self.gen.get_state())
        try:
            w = super().step(forward, epoch)
            self.gen.set_state(torch.get_rng_state())
        finally:
            torch.set_rng_state(saved)
        return w


class UWRef(LibMTLReference):
    """UW's log-variances are model parameters: set from the recorded ones before each step."""

    name = "UW"

    def set_log_var(self, value: Tensor) -> None:
        with torch.no_grad():
            self.method.loss_scale.copy_(value)
        self.method.loss_scale.grad = None


class CAGradRef(LibMTLReference):
    name, kwargs, factor = "CAGrad", {"calpha": 0.5, "rescale": 1}, 3.0  # T: EW's sum scale
    weights_comparable = False  # LibMTL returns the dual's simplex weights, not the update's


class IMTLRef(LibMTLReference):
    """LibMTL's IMTL is IMTL-L + IMTL-G; its loss scale held at 0 (never stepped) leaves IMTL-G."""

    name, factor = "IMTL", 3.0


class PCGradRef(LibMTLReference):
    """PCGrad's ``random.shuffle`` of the projection order drawn from a generator seeded as the
    strategy's (``randperm``)."""

    name = "PCGrad"

    def __init__(self, net, num_tasks, seed: int = 0) -> None:
        super().__init__(net, num_tasks)
        gen = torch.Generator().manual_seed(seed)

        def shuffle(x: list) -> None:
            x[:] = [x[i] for i in torch.randperm(len(x), generator=gen).tolist()]

        sys.modules[type(self.method).__mro__[1].__module__].random = types.SimpleNamespace(shuffle=shuffle)


class GradNormRef(LibMTLReference):
    """LibMTL's GradNorm: weights ``T softmax(s)``, epoch 0 with weights 1 and ``L(0)`` its mean.
    Two settings follow the paper where LibMTL differs, as the project documents: the norms are
    taken on the last shared layer, and the network descends ``sum_k w_k L_k`` (heads weighted).
    The logits step with Adam at lr 0.025, no weight decay."""

    name, kwargs = "GradNorm", {"alpha": 1.5}

    def __init__(self, net, num_tasks) -> None:
        super().__init__(net, num_tasks)
        self.opt = torch.optim.Adam([self.method.loss_scale], lr=0.025)

    def share_params(self):
        return list(self.net.trunk[2].parameters())

    def step(self, forward, epoch):
        self.method.loss_scale.grad = None
        w = super().step(forward, epoch).float()
        if epoch >= 1:  # the norms' passes left LibMTL's gradients; the network's are sum w_k L_k
            self.opt.step()
            self.net.zero_grad(set_to_none=True)
            sum(wk * loss for wk, loss in zip(w.tolist(), forward(), strict=True)).backward()
        return w.double()


# --- the authors' equations, float64 ---------------------------------------------------------


def per_task_grads(net: nn.Module, losses: Sequence[Tensor], shared: Sequence[nn.Parameter]):
    """(T, P) shared gradients and, per task, its head's gradients (float64 network)."""
    rows, heads = [], []
    for k, loss in enumerate(losses):
        head = list(list(net.heads.values())[k].parameters())
        g = torch.autograd.grad(loss, [*shared, *head], retain_graph=True, allow_unused=True)
        rows.append(torch.cat([(x if x is not None else torch.zeros_like(p)).reshape(-1)
                               for x, p in zip(g[: len(shared)], shared, strict=True)]))  # fmt: skip
        heads.append((head, g[len(shared) :]))
    return torch.stack(rows), heads


def write(params: Sequence[nn.Parameter], flat: Tensor) -> None:
    i = 0
    for p in params:
        n = p.numel()
        p.grad = flat[i : i + n].reshape(p.shape).clone()
        i += n


def write_heads(heads, weights: Sequence[float]) -> None:
    for (params, grads), w in zip(heads, weights, strict=True):
        for p, g in zip(params, grads, strict=True):
            if g is not None:
                p.grad = w * g


class NashRef(Reference):
    """Nash-MTL (Navon et al., 2022): alpha > 0 with alpha_k (G alpha)_k = 1 on the raw Gram of the
    shared gradients, found by scipy's ``fsolve`` in log space; d = alpha J; heads alpha_k grad L_k."""

    def step(self, forward, epoch):
        J, heads = per_task_grads(self.net, forward(), self.shared())
        G = (J @ J.T).numpy()

        def residual(log_a):
            a = np.exp(log_a)
            return np.log(a * (G @ a))

        log_a = fsolve(residual, -0.5 * np.log(np.diag(G)), xtol=1e-14)
        alpha = torch.as_tensor(np.exp(log_a))
        write(self.shared(), alpha @ J)
        write_heads(heads, alpha.tolist())
        return alpha


class DBMTLRef(Reference):
    """DB-MTL (Lin et al., 2023): g_k = grad log L_k; m_k = beta_t m_k + (1 - beta_t) g_k with
    beta_t = beta / t^sigma; d = sum_k (max_j ||m_j|| / ||m_k||) m_k; heads grad log L_k."""

    def __init__(self, net, num_tasks, beta: float = 0.9, sigma: float = 0.5) -> None:
        super().__init__(net, num_tasks)
        self.beta, self.sigma, self.t, self.m = beta, sigma, 0, None

    def step(self, forward, epoch):
        J, heads = per_task_grads(self.net, [torch.log(loss + 1e-8) for loss in forward()], self.shared())
        self.t += 1
        b = self.beta / self.t**self.sigma
        self.m = (1 - b) * J if self.m is None else b * self.m + (1 - b) * J
        norms = self.m.norm(dim=1)
        w = norms.max() / (norms + 1e-8)
        write(self.shared(), w @ self.m)
        write_heads(heads, [1.0] * len(heads))
        return w


class AlignedRef(Reference):
    """Aligned-MTL (Senushkin et al., 2023), scale "min": G = J J^T = V diag(l) V^T over the
    eigenvalues above l_max T eps; B = sqrt(l_min) V diag(l)^-1/2 V^T; alpha = B 1; d = alpha J."""

    def step(self, forward, epoch):
        J, heads = per_task_grads(self.net, forward(), self.shared())
        lam, V = np.linalg.eigh((J @ J.T).numpy())
        keep = lam > lam.max() * len(lam) * np.finfo(np.float32).eps
        lam, V = lam[keep], V[:, keep]
        B = math.sqrt(lam.min()) * V @ np.diag(lam**-0.5) @ V.T
        alpha = torch.as_tensor(B.sum(axis=1))
        write(self.shared(), alpha @ J)
        write_heads(heads, [1.0] * len(heads))
        return alpha


class FAMORef(Reference):
    """FAMO (Liu et al., 2023): z = softmax(xi), D = L - m + 1e-8, c = sum z / D; the network
    descends sum_k z_k log D_k / c (weights z_k / (c D_k), heads included); after the step, with
    the new losses D', xi takes a torch Adam step (lr 0.025, weight decay 1e-3) along
    (dz/dxi)^T (log D - log D')."""

    def __init__(self, net, num_tasks) -> None:
        super().__init__(net, num_tasks)
        self.xi = torch.zeros(num_tasks, dtype=torch.float64, requires_grad=True)
        self.opt = torch.optim.Adam([self.xi], lr=0.025, weight_decay=1e-3)
        self.prev = None

    def step(self, forward, epoch):
        D = torch.stack(forward()) + 1e-8
        z = torch.softmax(self.xi.detach(), dim=0)
        c = (z / D.detach()).sum()
        (z * torch.log(D) / c).sum().backward()
        self.prev = D.detach()
        return z / (c * D.detach())

    def after_step(self, recompute) -> None:
        new = recompute().detach().double() + 1e-8
        delta = torch.log(self.prev) - torch.log(new)
        with torch.enable_grad():
            z = torch.softmax(self.xi, dim=0)
            (g,) = torch.autograd.grad(z, self.xi, grad_outputs=delta)
        self.opt.zero_grad()
        self.xi.grad = g
        self.opt.step()


def dual_cone_weights(G: np.ndarray, u: np.ndarray, norm_eps: float = 0.0, reg_eps: float = 1e-4):
    """The weights ``w`` of the projection of ``J^T u`` onto the dual cone of the rows of ``J``: the
    solution of ``min_v v^T G v`` subject to ``v >= u`` (Quinton & Rey 2024, Proposition 1), on
    ``G / tr(G) + reg_eps I`` (zero when the trace is below ``norm_eps``), as a bounded least-squares
    problem in ``z = v - u >= 0`` on the Cholesky factor (scipy's BVLS)."""
    trace = np.trace(G)
    G = (G / trace if trace >= norm_eps else np.zeros_like(G)) + reg_eps * np.eye(len(G))
    L = np.linalg.cholesky(G)
    z = lsq_linear(L.T, -L.T @ u, bounds=(0.0, np.inf), method="bvls", tol=1e-15).x
    return u + z


class ProjectionRef(Reference):
    """Heads unweighted; the shared update ``alpha J`` with ``alpha`` of the mean-scaled method."""

    factor = 3.0  # T: EW's sum scale

    def alpha(self, G: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def step(self, forward, epoch):
        J, heads = per_task_grads(self.net, forward(), self.shared())
        alpha = torch.as_tensor(self.alpha((J @ J.T).numpy()))
        write(self.shared(), alpha @ J)
        write_heads(heads, [1.0] * len(heads))
        return alpha


class UPGradRef(ProjectionRef):
    """UPGrad (Quinton & Rey 2024): the mean of the projections of every g_i onto the dual cone."""

    def alpha(self, G):
        T = len(G)
        return sum(dual_cone_weights(G, np.eye(T)[i] / T) for i in range(T))


class DualProjRef(ProjectionRef):
    """DualProj: the mean gradient projected onto the dual cone (GEM's projection)."""

    def alpha(self, G):
        return dual_cone_weights(G, np.full(len(G), 1.0 / len(G)))


class MGDARef(ProjectionRef):
    """MGDA (Sener & Koltun 2018, Algorithm 2): Frank-Wolfe over the simplex for the min-norm point
    of the gradients' convex hull from alpha = 1/T; each step moves towards the vertex
    ``t = argmin_r (G alpha)_r`` by the exact line search of their Algorithm 1 between the current
    point and ``g_t``; stops once the step is below ``eps`` (0.001) or after 100 steps."""

    def alpha(self, G, eps: float = 1e-3, iters: int = 100):
        T = len(G)
        alpha = np.full(T, 1.0 / T)
        for _ in range(iters):
            t = int(np.argmin(G @ alpha))
            cur, cross, vert = alpha @ G @ alpha, alpha @ G[:, t], G[t, t]
            if cross >= vert:  # Algorithm 1's cases, theta = g_t, theta_bar = the current point
                gamma = 1.0
            elif cross >= cur:
                gamma = 0.0
            else:
                gamma = (cur - cross) / (cur + vert - 2 * cross)
            alpha = (1 - gamma) * alpha + gamma * np.eye(T)[t]
            if gamma < eps:
                break
        return alpha


REFERENCES = {
    "ew": EWRef,
    "static": StaticRef,
    "dwa": DWARef,
    "rlw": RLWRef,
    "uw": UWRef,
    "gradnorm": GradNormRef,
    "cagrad": CAGradRef,
    "imtl_g": IMTLRef,
    "pcgrad": PCGradRef,
    "nash_mtl": NashRef,
    "db_mtl": DBMTLRef,
    "aligned_mtl": AlignedRef,
    "famo": FAMORef,
    "upgrad": UPGradRef,
    "dualproj": DualProjRef,
    "mgda": MGDARef,
}
FLOAT64 = {"nash_mtl", "db_mtl", "aligned_mtl", "famo", "upgrad", "dualproj", "mgda"}
