"""A trained checkpoint's actor and safety critic as numpy controllers.

Both controllers follow the ``reset(seed)`` / ``act(obs, info)`` protocol and run numpy
copies of the checkpoint's layers (per-step torch calls are orders of magnitude slower
than the numpy deployment policy at batch size 1).

- :class:`StochasticPolicy` — the trained stochastic actor ``a ~ pi(.|s)``, which the safety
  critic is the value of (``v1_target_action = "sample"``);
- :class:`CertificateFilter` — the deployed (mean) action of the actor, kept while the
  checkpoint's own certificate of it is high enough, else replaced by the safest of a few
  samples of the actor by that certificate (the learned certificate as a filter).

The filter's rule, with ``c(s, a) = (1 - gamma) min_k Q1_k(s, a)`` (the per-action form of
the certificate ``c(s) = (1 - gamma) V1(s)``) and ``a0 = tanh(mu(s))``::

    c(s, a0) >= threshold  ->  a0                       (passthrough)
    otherwise              ->  argmax_{a in {a0, a_1..a_N}} c(s, a),   a_j ~ pi(.|s)

and with ``margin = m > 0`` the best candidate replaces ``a0`` only when its certificate
is higher by more than ``m`` (a rule that does not depend on the critic's level alone).

``Q1(s, a)`` is the safety value of taking ``a`` and following ``pi`` after it, so where the
filter acts it takes a greedy step on the safety value: by the critic, the chosen action is
at least as safe as ``a0``, and (with enough samples) as a typical action of ``pi``. It is
not a guarantee: policy improvement would need ``Q1(s, a) >= V1(s)`` at every state, and
the mean action passes unchecked against ``V1`` wherever ``c(s, a0) >= threshold``; the
critic is a fit. The candidates are drawn from ``pi`` itself because the critic was fitted
on ``pi``'s actions: actions far from them (a grid over the action box, say) are
extrapolation. What the sensors cannot see the critic cannot know: the filter acts on the
observation only.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = ["CertificateFilter", "CertifiedAction", "NumpyActor", "NumpySafetyCritic",
           "StochasticPolicy"]


class NumpyActor:
    """Numpy float64 copy of :class:`learners.networks.Actor` (mean and Gaussian sample)."""

    def __init__(self, actor) -> None:
        from learners.networks import LOG_STD_MAX, LOG_STD_MIN

        def layer(m):
            return m.weight.detach().double().numpy(), m.bias.detach().double().numpy()

        self._trunk = [layer(m) for m in actor.trunk if hasattr(m, "weight")]
        self._mean = layer(actor.mean)
        self._log_std = layer(actor.log_std)
        self._log_std_range = (LOG_STD_MIN, LOG_STD_MAX)
        self.act_dim = int(self._mean[0].shape[0])

    def heads(self, obs) -> tuple[np.ndarray, np.ndarray]:
        """``(mu(s), sigma(s))`` of one observation, as ``Actor`` computes them."""
        x = np.asarray(obs, dtype=float)
        for w, b in self._trunk:
            x = np.maximum(w @ x + b, 0.0)
        mu = self._mean[0] @ x + self._mean[1]
        lo, hi = self._log_std_range
        log_std = lo + 0.5 * (hi - lo) * (np.tanh(self._log_std[0] @ x + self._log_std[1]) + 1)
        return mu, np.exp(log_std)

    def sample(self, obs, noise: np.ndarray) -> np.ndarray:
        """``tanh(mu(s) + sigma(s) * noise)``; noise of shape (act_dim,) or (N, act_dim)."""
        mu, std = self.heads(obs)
        return np.tanh(mu + std * noise)


class NumpySafetyCritic:
    """Numpy float32 copy of a checkpoint's safety critic: ``c(s, a)`` for many actions."""

    def __init__(self, critic) -> None:
        self.gamma = float(critic.gamma)
        self._w = [w.detach().numpy().astype(np.float32) for w in critic.q1.weights]
        self._b = [b.detach().numpy().astype(np.float32) for b in critic.q1.biases]

    def certificates(self, obs, actions: np.ndarray) -> np.ndarray:
        """``(1 - gamma) min_k Q1_k(obs, a)`` for each row ``a`` of ``actions`` (N, act_dim)."""
        acts = np.asarray(actions, dtype=np.float32)
        o = np.broadcast_to(np.asarray(obs, dtype=np.float32), (len(acts), np.size(obs)))
        x = np.concatenate([o, acts], axis=1)
        n = len(self._w)
        for i, (w, b) in enumerate(zip(self._w, self._b, strict=True)):
            x = x @ w + b  # (N, in) @ (2, in, out) -> (2, N, out)
            if i < n - 1:
                x = np.maximum(x, 0.0)
        return (1.0 - self.gamma) * x[..., 0].min(axis=0).astype(np.float64)


def _load(env, checkpoint: str | Path):
    import learners

    return learners.load_critic(checkpoint, env)


def _action_low(critic) -> np.ndarray | None:
    """The run's ``TrainConfig.action_low`` as an array (None: no floor)."""
    low = critic.config.action_low
    return None if low is None else np.asarray(low, np.float32)


class StochasticPolicy:
    """The trained *stochastic* actor ``a ~ pi(.|s)`` of a ``checkpoint.pt``.

    The safety critic (``v1_target_action = "sample"``) is the value of this policy, so the
    calibration study's repeated rollouts sample from it; ``reset(seed)`` seeds the action
    noise. Method option ``stochastic = true`` selects it instead of the deterministic
    ``controllers.policy`` deployment file.
    """

    def __init__(self, env, checkpoint: str | Path) -> None:
        critic = _load(env, checkpoint)
        self.actor = NumpyActor(critic.actor)
        self.act_dim = self.actor.act_dim
        self.action_low = _action_low(critic)
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(0 if seed is None else int(seed))

    def act(self, obs, info) -> np.ndarray:
        """``tanh(mu(s) + sigma(s) * noise)``, as ``learners.networks.Actor.sample``, floored
        at the run's ``action_low`` where it has one (as in training)."""
        a = self.actor.sample(obs, self._rng.standard_normal(self.act_dim)).astype(np.float32)
        return a if self.action_low is None else np.maximum(a, self.action_low)


class CertifiedAction(NamedTuple):
    """What :meth:`CertificateFilter.act` decided at its last call (``last_result``)."""

    action: np.ndarray
    """The action returned (normalised action space)."""
    status: str
    """``"passthrough"`` (the mean action kept) or ``"solved"`` (the safest candidate)."""
    certificate: float
    """``c(s, a)`` of the returned action."""
    nominal_certificate: float
    """``c(s, a0)`` of the actor's mean action."""
    intervened: bool
    """The returned action is not the mean action."""
    slack: float = 0.0
    """Always 0 (no constraint is relaxed); for the rollout's filter columns."""


class CertificateFilter:
    """The actor's mean action, filtered by the checkpoint's own safety critic.

    ``threshold`` is the certificate level below which the mean action is replaced (in
    (0, 1]; ``c`` estimates the discounted probability of staying safe), ``samples`` the
    number of actor samples the replacement is chosen from, ``margin`` (>= 0, default 0)
    how much more certified than the mean action the replacement must be. ``reset(seed)`` seeds the
    samples, so a seeded episode repeats exactly. See the module docstring for the rule.
    """

    def __init__(self, env, checkpoint: str | Path, threshold: float = 0.8,
                 samples: int = 64, margin: float = 0.0) -> None:
        if not float(margin) >= 0.0:
            raise ValueError(f"margin must be >= 0 (a certificate difference), got {margin!r}")
        if not 0.0 < float(threshold) <= 1.0:
            raise ValueError(f"threshold must be in (0, 1] (a certificate level), got "
                             f"{threshold!r}")
        if int(samples) < 1 or int(samples) != samples:
            raise ValueError(f"samples must be a positive integer, got {samples!r}")
        critic = _load(env, checkpoint)
        if critic.config.actor_ema > 0:
            raise ValueError(f"{checkpoint}: its deployed policy is the averaged actor "
                             f"(actor_ema = {critic.config.actor_ema}), which the safety critic "
                             f"in checkpoint.pt was not trained for; filter a run without "
                             f"actor_ema")
        self.actor = NumpyActor(critic.actor)
        self.critic = NumpySafetyCritic(critic)
        self.action_low = _action_low(critic)
        self.threshold, self.samples, self.margin = float(threshold), int(samples), float(margin)
        self._rng = np.random.default_rng(0)
        self.last_result: CertifiedAction | None = None

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(0 if seed is None else int(seed))
        self.last_result = None

    def _floor(self, a: np.ndarray) -> np.ndarray:
        """The action the policy applies: ``a`` floored at the run's ``action_low``. The
        certificates are of the actor's own actions, as the critic was trained on them."""
        return a if self.action_low is None else np.maximum(a, self.action_low)

    def act(self, obs, info) -> np.ndarray:
        mu, std = self.actor.heads(obs)
        a0 = np.tanh(mu).astype(np.float32)
        c0 = float(self.critic.certificates(obs, a0[None])[0])
        if c0 >= self.threshold:
            a0 = self._floor(a0)
            self.last_result = CertifiedAction(a0, "passthrough", c0, c0, False)
            return a0
        noise = self._rng.standard_normal((self.samples, self.actor.act_dim))
        cand = np.vstack([a0[None], np.tanh(mu + std * noise).astype(np.float32)])
        c = self.critic.certificates(obs, cand)
        best = int(np.argmax(c))
        if c[best] - c[0] <= self.margin:
            best = 0
        a = self._floor(cand[best])
        self.last_result = CertifiedAction(a, "solved", float(c[best]), c0, best != 0)
        return a
