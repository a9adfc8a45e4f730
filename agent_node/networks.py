"""The actor and critic networks of one agent (section 5 and appendix J.1 of the paper)."""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


def mlp(n_in: int, hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, n_out))


class GaussianActor(nn.Module):
    """π_θ(a|o): two hidden layers of ``hidden`` ReLU units, then linear heads for the mean and log-std of a
    Gaussian whose sample is squashed by tanh into [-1, 1]^A."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 128):
        super().__init__()
        self.body = nn.Sequential(nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.mean = nn.Linear(hidden, act_dim)
        self.log_std = nn.Linear(hidden, act_dim)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.body(obs)
        return self.mean(h), self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action and its log-probability (summed over action dimensions). ``generator``: the
        noise source (torch's global one if None)."""
        mean, log_std = self(obs)
        u = mean + log_std.exp() * torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        return torch.tanh(u), squashed_log_prob(u, mean, log_std)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self(obs)[0])


class NumpyPolicy:
    """The actor's per-step forward pass in numpy, for acting one observation at a time.

    A torch forward pass on a single observation costs ~0.4-0.6 ms of dispatch overhead in a process that has
    just woken up; the same three small matrix products in numpy cost tens of µs. The weights are copied from
    the torch actor whenever one of its parameters changed (torch bumps ``Tensor._version`` on every in-place
    update: optimizer steps, ``copy_``, ``load_state_dict``; assigning ``.data`` moves ``data_ptr``), so acting always uses the
    current policy. Sampling draws from its own seeded generator.
    """

    def __init__(self, actor: GaussianActor, rng: np.random.Generator):
        self.actor, self.rng = actor, rng
        self._stamp: tuple | None = None
        self._layers: list[tuple[np.ndarray, np.ndarray]] = []
        # walking the module tree for its parameters costs ~30 µs, more than the forward pass: the tensors are
        # looked up once (the actor's modules and parameters are never replaced, only written in place)
        self._params = list(actor.parameters())

    def weights_changed(self) -> None:
        """The actor's parameters were written where torch does not see it (through numpy): copy them again."""
        self._stamp = None

    def _refresh(self) -> None:
        stamp = tuple((p.data_ptr(), p._version) for p in self._params)
        if stamp == self._stamp:
            return
        linears = [m for m in self.actor.body if isinstance(m, nn.Linear)]
        self._layers = [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in linears]
        # both heads in one matrix: one product gives [mean, log std]
        heads = (self.actor.mean, self.actor.log_std)
        self._head = (np.concatenate([m.weight.detach().numpy() for m in heads]),
                      np.concatenate([m.bias.detach().numpy() for m in heads]))
        # every product writes into a buffer of its own: no allocation per layer and step
        self._buffers = [np.empty(w.shape[0], np.float32) for w, _ in [*self._layers, self._head]]
        self._stamp = stamp

    def __call__(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        self._refresh()
        h = np.asarray(obs, np.float32)
        for (w, b), out in zip(self._layers, self._buffers):
            np.matmul(w, h, out=out)
            np.add(out, b, out=out)
            h = np.maximum(out, np.float32(0.0), out=out)
        w, b = self._head
        heads = np.add(np.matmul(w, h, out=self._buffers[-1]), b, out=self._buffers[-1])
        dim = heads.shape[0] // 2
        if deterministic:
            return np.tanh(heads[:dim])
        noise = self.rng.standard_normal(dim, dtype=np.float32)
        # (np.minimum/np.maximum, not np.clip: the same values without np.clip's Python-level wrappers, ~5 µs)
        log_std = np.minimum(np.maximum(heads[dim:], LOG_STD_MIN), LOG_STD_MAX)
        return np.tanh(heads[:dim] + np.exp(log_std) * noise)


def squashed_log_prob(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(u; mean, std) - Σ log(1 - tanh(u)^2), the latter written stably as 2(log 2 - u - softplus(-2u))."""
    gauss = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    jacobian = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
    return (gauss - jacobian).sum(-1)


class MLPCritic(nn.Module):
    """Q(o, a) over every agent's observation and action, concatenated in agent order: (B, N, D), (B, N, A) -> (B,)."""

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, hidden: int = 128):
        super().__init__()
        self.net = mlp(n_agents * (obs_dim + act_dim), hidden, 1)

    def forward(self, obs_BND: torch.Tensor, act_BNA: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs_BND.flatten(1), act_BNA.flatten(1)], dim=1)
        return self.net(x).squeeze(-1)
