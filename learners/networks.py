"""SAC networks (Haarnoja et al. 2018): a tanh-Gaussian actor and twin Q critics.

The actor is float64. Stage 2 asserts ``applied_step . g1 >= 0`` on the parameter delta
actually written into the network; in float32 the rounding of ``theta + lr * e`` alone
perturbs that inner product by ~1e-8 relative to ``||g1||``, the same size as the
tolerance, whenever the constraint binds (``e . g1 = 0`` exactly). In float64 the
rounding is ~1e-16. The critics are float32; actions are cast at their input.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["LOG_STD_MAX", "LOG_STD_MIN", "Actor", "TwinQ", "flat_grad", "n_params"]

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


def _init_linear(layer: nn.Linear, gen: torch.Generator) -> None:
    """PyTorch's default Linear initialisation, drawn from an explicit generator."""
    nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=gen)
    bound = 1.0 / math.sqrt(layer.in_features)
    nn.init.uniform_(layer.bias, -bound, bound, generator=gen)


def _mlp(sizes: list[int], dtype: torch.dtype, gen: torch.Generator) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1], dtype=dtype)
        _init_linear(lin, gen)
        layers.append(lin)
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """tanh-Gaussian policy on normalised actions in [-1, 1]^k.

    ``trunk`` (ReLU MLP) -> ``mean`` and ``log_std`` heads; the deterministic action is
    ``tanh(mean)``. :meth:`deterministic_layers` is what ``policy.npz`` stores.
    """

    activation = "relu"

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], gen: torch.Generator
    ) -> None:
        super().__init__()
        dt = torch.float64
        self.trunk = _mlp([obs_dim, *hidden], dt, gen)
        self.trunk.append(nn.ReLU())
        self.mean = nn.Linear(hidden[-1], act_dim, dtype=dt)
        self.log_std = nn.Linear(hidden[-1], act_dim, dtype=dt)
        _init_linear(self.mean, gen)
        _init_linear(self.log_std, gen)

    def _heads(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.trunk(obs.to(torch.float64))
        # Soft clamp of the log standard deviation (as CleanRL's SAC), smooth in theta.
        log_std = torch.tanh(self.log_std(x))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1.0)
        return self.mean(x), log_std

    def sample(self, obs: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised action ``tanh(mu + sigma * noise)`` and its log-density."""
        mu, log_std = self._heads(obs)
        u = mu + log_std.exp() * noise
        a = torch.tanh(u)
        # log N(u; mu, sigma) - sum log(1 - tanh(u)^2), the latter in the stable form
        # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)).
        logp = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        logp = logp - (2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))).sum(-1)
        return a, logp

    def act_mean(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic (deployed) action ``tanh(mean)``."""
        return torch.tanh(self._heads(obs)[0])

    def deterministic_layers(self) -> list[nn.Linear]:
        """The Linear layers of the path obs -> tanh(mean), in order."""
        return [m for m in self.trunk if isinstance(m, nn.Linear)] + [self.mean]


class TwinQ(nn.Module):
    """Two Q networks ``Q(s, a)`` evaluated as one batched ensemble (``torch.baddbmm``)."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], gen: torch.Generator
    ) -> None:
        super().__init__()
        sizes = [obs_dim + act_dim, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i in range(len(sizes) - 1):
            w = torch.empty(2, sizes[i], sizes[i + 1])
            b = torch.empty(2, 1, sizes[i + 1])
            for k in range(2):
                lin = nn.Linear(sizes[i], sizes[i + 1])
                _init_linear(lin, gen)
                w[k] = lin.weight.detach().T
                b[k, 0] = lin.bias.detach()
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """``(2, B)``: both critics' values."""
        x = torch.cat([obs.to(torch.float32), act.to(torch.float32)], dim=-1)
        x = x.unsqueeze(0).expand(2, *x.shape)
        n = len(self.weights)
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b, x, w)
            if i < n - 1:
                x = torch.relu(x)
        return x.squeeze(-1)


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def flat_grad(output: torch.Tensor, params: list[torch.Tensor], retain_graph: bool) -> torch.Tensor:
    """d output / d params, flattened into one float64 vector (zeros for unused params)."""
    grads = torch.autograd.grad(output, params, retain_graph=retain_graph, allow_unused=True)
    return torch.cat(
        [
            (torch.zeros_like(p) if g is None else g).reshape(-1).to(torch.float64)
            for p, g in zip(params, grads, strict=True)
        ]
    )
