"""VIME (Houthooft et al., 2016): an information-gain bonus from a Bayesian dynamics model.

A Bayesian neural network ``p(s' | s, a, w)`` with a fully factorised Gaussian
posterior ``q(w) = N(mu, softplus(rho)^2)`` is trained by variational inference on a
replay pool of past transitions. The bonus of a transition is the KL divergence
between the posterior after one update on that transition and the posterior before,
``KL[q'(w) || q(w)]``, computed by the second-order approximation of the VIME
authors' code: one step ``-lambda H^-1 g`` with the diagonal Hessian ``H`` of the KL
at ``q' = q`` gives ``KL ~= sum(lambda^2 g^2 / H)``. Bonuses are divided by the mean
of the medians of the last batches' bonuses, scaled by ``eta`` and added to the reward.

Every setting below is the VIME authors' (openai/vime; ``experiments/run_trpo_expl.py``
sets the experiment's values, ``algos/batch_polopt_expl.py``, ``dynamics/bnn.py`` and
``sampler/parallel_sampler_expl.py`` the others):

=========================  ===========  ==============================================
setting                    value        source
=========================  ===========  ==============================================
eta                        1e-4         run_trpo_expl.py ``etas``
hidden layers              [32], ReLU   ``unn_n_hidden``, ``trans_func=rectify``
both layers Bayesian       yes          ``unn_layers_type=[1, 1]``
BNN learning rate (Adam)   1e-4         ``unn_learning_rate``
replay pool                1e6          ``replay_pool_size``
updates per batch          5000         ``n_updates_per_sample``
pool batch                 10           ``pool_batch_size`` default
pool size before training  500          ``min_pool_size`` default
weight samples             10           ``snn_n_samples``
prior std                  0.5          ``prior_sd`` default
likelihood std             5.0          BNN ``likelihood_sd`` default
ELBO KL weight             1/5          ``n_batches = 5`` (train())
second-order step          0.01         ``step_size`` in the sampler
bonus clip                 [0, 1000]    the sampler
normalisation              mean of the  ``use_kl_ratio_q``, ``kl_q_len = 10``
                           last 10
                           medians
inputs                     standardised by the pool's mean and std (``mean_obs_act``)
first batch                no bonus     ``process_samples`` (``itr > 0``)
weight means init          N(0, 1)      ``lasagne.init.Normal(1., 0.)``
=========================  ===========  ==============================================

One departure, as the task asks: the authors' sampler overrides ``kl_batch_size`` with
64, so their "per-transition" KL is one KL per 64 consecutive transitions; here each
transition gets its own (per-sample gradients through ``torch.func``).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, cast

import torch
from tensordict import TensorDictBase
from torch import nn
from torch.func import grad, vmap

__all__ = ["BayesianDynamics", "BayesianLinear", "VIME"]


def _softplus_inv(x: float) -> float:
    return math.log(math.expm1(x))


class BayesianLinear(nn.Module):
    """The parameters of a linear layer with factorised Gaussian weights and biases."""

    def __init__(self, n_in: int, n_out: int, prior_sd: float) -> None:
        super().__init__()
        self.mu = nn.Parameter(torch.randn(n_in, n_out))
        self.rho = nn.Parameter(torch.full((n_in, n_out), _softplus_inv(prior_sd)))
        self.b_mu = nn.Parameter(torch.randn(n_out))
        self.b_rho = nn.Parameter(torch.full((n_out,), _softplus_inv(prior_sd)))


def _kl_to_prior(mu: torch.Tensor, rho: torch.Tensor, prior_sd: float) -> torch.Tensor:
    sd = nn.functional.softplus(rho)
    return (((mu**2 + sd**2) / (2 * prior_sd**2)) + math.log(prior_sd) - sd.log() - 0.5).sum()


class BayesianDynamics(nn.Module):
    """``s' ~ f_w(s, a)``: a Bayesian MLP with Gaussian likelihood (VIME's BNN).

    Weights are sampled per row by local reparameterisation (Kingma et al., 2015), as
    the authors' layers do.

    Args:
        in_dim: input size (observation + action).
        out_dim: output size (next observation).
        hidden: hidden layer sizes (ReLU).
        prior_sd: prior standard deviation of every weight.
        likelihood_sd: standard deviation of the Gaussian likelihood.
        n_samples: weight samples per prediction (Monte Carlo).
        kl_weight: weight of ``KL[q || prior]`` in the loss (``1 / n_batches``).
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        hidden: tuple[int, ...] = (32,),
        *,
        prior_sd: float = 0.5,
        likelihood_sd: float = 5.0,
        n_samples: int = 10,
        kl_weight: float = 0.2,
    ) -> None:
        super().__init__()
        sizes = [in_dim, *hidden, out_dim]
        self.layers = nn.ModuleList(BayesianLinear(a, b, prior_sd) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        self.prior_sd, self.likelihood_sd = prior_sd, likelihood_sd
        self.n_samples, self.kl_weight = n_samples, kl_weight

    def _params(self) -> dict[str, torch.Tensor]:
        return dict(self.named_parameters())

    def predict(self, x: torch.Tensor, params: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """One prediction with one weight sample per row."""
        p = self._params() if params is None else params
        n = len(self.layers)
        for i in range(n):
            mean = x @ p[f"layers.{i}.mu"] + p[f"layers.{i}.b_mu"]
            var = (x * x) @ nn.functional.softplus(p[f"layers.{i}.rho"]) ** 2 + nn.functional.softplus(
                p[f"layers.{i}.b_rho"]
            ) ** 2
            x = mean + var.sqrt() * torch.randn_like(mean)
            if i < n - 1:
                x = torch.relu(x)
        return x

    forward = predict

    def nll(self, x: torch.Tensor, y: torch.Tensor, params: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """``-E_q[log p(y | x, w)]`` summed over rows, averaged over ``n_samples`` draws."""
        pred = self.predict(x.expand(self.n_samples, *x.shape), params)
        log_p = (
            -0.5 * ((y - pred) / self.likelihood_sd) ** 2 - math.log(self.likelihood_sd) - 0.5 * math.log(2 * math.pi)
        )
        return -log_p.sum() / self.n_samples

    def kl_to_prior(self) -> torch.Tensor:
        layers = cast(list[BayesianLinear], list(self.layers))  # (a ModuleList's items are Modules)
        total = sum(
            _kl_to_prior(layer.mu, layer.rho, self.prior_sd) + _kl_to_prior(layer.b_mu, layer.b_rho, self.prior_sd)
            for layer in layers
        )
        return cast(torch.Tensor, total)  # (sum starts at 0: a tensor once a layer is added)

    def loss(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """The negative ELBO of a minibatch (as the authors weigh it)."""
        return self.kl_weight * self.kl_to_prior() + self.nll(x, y)

    def info_gain(self, x: torch.Tensor, y: torch.Tensor, step_size: float = 0.01) -> torch.Tensor:
        """``KL[q' || q]`` after a second-order step on each row alone: ``[B]``, >= 0.

        For a weight with ``sd = softplus(rho)`` the KL's diagonal Hessian at ``q' = q``
        is ``1 / sd^2`` in ``mu`` and ``2 sigmoid(rho)^2 / sd^2`` in ``rho``; the step
        ``-lambda H^-1 g`` on the row's negative log-likelihood then moves the KL by
        ``lambda^2 g^2 / H`` (summed; the authors' expression, without the 1/2).
        """
        params = {k: v.detach() for k, v in self.named_parameters()}

        def row_nll(p: dict[str, torch.Tensor], xi: torch.Tensor, yi: torch.Tensor) -> torch.Tensor:
            return self.nll(xi.unsqueeze(0), yi.unsqueeze(0), p)

        grads = vmap(grad(row_nll), in_dims=(None, 0, 0), randomness="different")(params, x, y)
        kl = torch.zeros(x.shape[0], dtype=x.dtype)
        for name, g in grads.items():
            value = params[name]
            if name.endswith("rho"):
                inv_h = nn.functional.softplus(value) ** 2 / (2 * torch.sigmoid(value) ** 2)
            else:  # a mean: its variance is the rho beside it
                inv_h = nn.functional.softplus(params[name[: -len("mu")] + "rho"]) ** 2
            kl = kl + (step_size**2 * g**2 * inv_h).reshape(x.shape[0], -1).sum(1)
        return kl.clamp(0.0, 1000.0)


class VIME:
    """The VIME bonus for batches of transitions, and the dynamics model's training.

    Call :meth:`bonus` on each collected batch (before :meth:`update`): it returns
    ``eta * KL / mean(recent medians)`` per transition, shaped like
    ``("next", "reward")`` (zeros for the first batch, as the authors do), and
    :meth:`update` then puts the batch into the replay pool and trains the BNN.

    Args:
        obs_dim, act_dim: sizes of observations and actions.

    Keyword Args:
        eta: bonus scale. Defaults and sources: see the module docstring.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        eta: float = 1e-4,
        hidden: tuple[int, ...] = (32,),
        learning_rate: float = 1e-4,
        pool_size: int = 1_000_000,
        updates_per_batch: int = 5000,
        pool_batch_size: int = 10,
        min_pool_size: int = 500,
        n_samples: int = 10,
        prior_sd: float = 0.5,
        likelihood_sd: float = 5.0,
        step_size: float = 0.01,
        median_window: int = 10,
        seed: int = 0,
    ) -> None:
        if eta < 0 or updates_per_batch < 0 or pool_size < 1:
            raise ValueError("eta and updates_per_batch must be >= 0, pool_size >= 1")
        gen = torch.random.fork_rng()
        with gen:
            torch.manual_seed(seed)
            self.model = BayesianDynamics(
                obs_dim + act_dim, obs_dim, hidden, prior_sd=prior_sd, likelihood_sd=likelihood_sd, n_samples=n_samples
            )
        self.opt = torch.optim.Adam(self.model.parameters(), lr=learning_rate)
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.eta, self.step_size = float(eta), float(step_size)
        self.updates_per_batch, self.pool_batch_size = int(updates_per_batch), int(pool_batch_size)
        self.min_pool_size = int(min_pool_size)
        self._pool = torch.zeros(pool_size, 2 * obs_dim + act_dim)
        self._pool_n = self._pool_at = 0
        self._medians: deque[float] = deque(maxlen=median_window)
        self._gen = torch.Generator().manual_seed(seed)
        self.batches_seen = 0

    # ------------------------------------------------------------------ data
    def _rows(self, td: TensorDictBase) -> torch.Tensor:
        obs = td["observation"].reshape(-1, self.obs_dim).float()
        act = td["action"].reshape(-1, self.act_dim).float()
        nxt = td["next", "observation"].reshape(-1, self.obs_dim).float()
        return torch.cat([obs, act, nxt], -1)

    def _stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        pool = self._pool[: self._pool_n]
        return pool.mean(0), pool.std(0) + 1e-8

    def _inputs(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, std = self._stats()
        z = (rows - mean) / std
        d, a = self.obs_dim, self.act_dim
        # Next observations standardised by the observations' statistics (as the authors).
        nxt = (rows[:, d + a :] - mean[:d]) / std[:d]
        return z[:, : d + a], nxt

    def __len__(self) -> int:
        """Transitions in the replay pool."""
        return self._pool_n

    # ------------------------------------------------------------------ the bonus
    def info_gain(self, td: TensorDictBase) -> torch.Tensor:
        """The raw (unnormalised) ``KL[q' || q]`` of every transition in ``td``: ``[N]``."""
        if self._pool_n < 2:
            raise RuntimeError("VIME.info_gain needs a replay pool (call update() first)")
        x, y = self._inputs(self._rows(td))
        return self.model.info_gain(x, y, self.step_size)

    def bonus(self, td: TensorDictBase) -> torch.Tensor:
        """``eta * KL / mean(recent medians)``, shaped like ``td["next", "reward"]``."""
        shape = td["next", "reward"].shape
        self.batches_seen += 1
        if self.batches_seen == 1 or self._pool_n < 2:
            return torch.zeros(shape)
        kl = self.info_gain(td)
        self._medians.append(float(kl.median()))
        scale = sum(self._medians) / len(self._medians)
        return (self.eta * kl / max(scale, 1e-12)).reshape(shape)

    # ------------------------------------------------------------------ training
    def add(self, td: TensorDictBase) -> None:
        rows = self._rows(td)
        n, cap = len(rows), len(self._pool)
        idx = (self._pool_at + torch.arange(n)) % cap
        self._pool[idx] = rows
        self._pool_at = int((self._pool_at + n) % cap)
        self._pool_n = min(self._pool_n + n, cap)

    def train(self, updates: int | None = None) -> dict[str, float]:
        """``updates`` Adam steps on minibatches from the pool; the loss before and after."""
        updates = self.updates_per_batch if updates is None else updates
        if self._pool_n < self.min_pool_size or updates == 0:
            return {}
        x, y = self._inputs(self._pool[: self._pool_n])
        idx = torch.randint(self._pool_n, (updates, self.pool_batch_size), generator=self._gen)
        probe = idx[:64].reshape(-1)  # the first minibatches, to report progress on
        before = self.elbo_loss(x[probe], y[probe])
        for rows in idx:
            loss = self.model.loss(x[rows], y[rows])
            self.opt.zero_grad()
            loss.backward()
            self.opt.step()
        return {"loss_before": before, "loss_after": self.elbo_loss(x[probe], y[probe])}

    def elbo_loss(self, x: torch.Tensor, y: torch.Tensor) -> float:
        with torch.no_grad():
            return float(self.model.loss(x, y)) / max(len(x), 1)

    def update(self, td: TensorDictBase) -> dict[str, float]:
        """Adds a batch to the replay pool, then trains the model on the pool."""
        self.add(td)
        return self.train()

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, Any]:
        return {
            "model": self.model.state_dict(),
            "opt": self.opt.state_dict(),
            "pool": self._pool[: self._pool_n].clone(),
            "pool_at": self._pool_at,
            "medians": list(self._medians),
            "gen": self._gen.get_state(),
            "batches_seen": self.batches_seen,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.opt.load_state_dict(state["opt"])
        n = len(state["pool"])
        self._pool[:n] = state["pool"]
        self._pool_n, self._pool_at = n, int(state["pool_at"])
        self._medians = deque(state["medians"], maxlen=self._medians.maxlen)
        self._gen.set_state(state["gen"])
        self.batches_seen = int(state["batches_seen"])
