"""One SAC-based trainer for CAC (Xie et al., ICRA 2025) and its baselines.

Critics (DESIGN.md §1):

- **Safety critic** ``Q1`` — trained on ``r1`` alone, without entropy in its target::

      y1 = r1 + gamma * V1'(s')        V1'(s') = min_k Q1_targ_k(s', a'),
                                       a' ~ pi(s')   (v1_target_action = "sample"), or
                                       a' = tanh(mean(s'))        ("mean")
      collision (absorbing, unsafe):   y1 = r1                   (every future r1 is 0)
      goal (absorbing, safe):          y1 = r1 + gamma / (1 - gamma)   (every future r1 is 1)
      time-limit truncation:           bootstrap from s' as usual (not terminal)

  so that ``V1 in (0, 1/(1-gamma)]`` and the certificate ``c(s) = (1 - gamma) V1(s)`` is in
  (0, 1]. The default ``"sample"`` makes V1 the value of the stochastic policy being trained
  (the J1 whose gradient Stage 2 protects); ``"mean"`` makes it the value of the deployed
  deterministic policy.
- **Task critic** ``Q2`` — soft (SAC) critic on the task reward: ``r2`` (Eq. 2,
  ``task_reward = "clf"``) or ``r_dense``; for ``balanced`` on ``w r1 + (1 - w) r_task``.
  Absorbing ends: the robot stays at its final state forever, where Eq. (2) pays
  ``-beta0 l(s_T)`` per step, so the bootstrap is ``V_T = -beta0 l(s_T) / (1 - gamma)``;
  for ``r_dense`` the future is 0 (``V_T = 0``); a mix bootstraps with the mix of the two
  terminal values. No entropy accrues after an absorbing end. Truncation bootstraps.

Actor:

- Stage 1 (and single-stage SAC): Adam on ``alpha log pi - min Q`` (Q1 in Stage 1; Q2 for
  goal_only / balanced); entropy is in the actor's loss only, never in Q1's target.
- Stage 2: per update, on one minibatch and one reparameterisation sample,
  ``g1 = grad_theta E[min Q1(s, pi(s))]`` (no entropy) and
  ``g2 = grad_theta E[min Q2(s, pi(s)) - alpha log pi]``; the step is Eq. (3)'s ``e``
  (``sgd``: ``theta += lr e``) or Eq. (3) in the RMSprop metric ``P = 1/(sqrt(v) + eps)``
  with ``v`` the running mean of ``g2^2`` (``rmsprop``: ``theta += lr P^{1/2} z``), so that
  ``(theta_new - theta_old) . g1 >= 0``; that inner product is measured on the parameters
  actually written and logged every update. ``unrestricted`` takes the same step with
  ``e = g2``. Stage 2 starts from Stage 1's actor, critics, temperature and replay data,
  keeps training Q1 on ``r1`` (Algorithm 1, line 15) and never takes random actions.
  With ``cert_recent = w``, ``g1`` (and the guards' statistic) is taken on a second
  minibatch drawn from the ``w`` most recent transitions instead of the update's one.
  With a guard (``cert_tolerance``, ``collision_guard``) the update may instead be a
  recovery step: ``P g1`` at the task step's length (``recovery_step = "j1"``), the same
  step along the gradient of ``J1 + alpha H = E[min Q1 - alpha log pi]`` on the
  certificate's minibatch (``"j1_entropy"``), or Stage 1's Adam step on
  ``alpha log pi - min Q1`` (``"stage1"``).

The environment is any batched env with the ``safenav.make_vec`` interface (same-step
autoreset, ``info`` arrays ``r1, r2, r_dense, l, outcome, final_obs``, ``alpha0``,
``beta0``, ``single_observation_space``, ``single_action_space``).

The log (``log.csv``) has one row per gradient update; an empty cell means "not computed
in this update". Columns: ``q1_loss``/``q2_loss`` and ``q1_mean``/``q2_mean`` (TD loss and
mean Q of each critic on the batch), ``certificate_mean`` (``(1 - gamma)`` times
``q1_mean``), ``actor_loss`` (the minimised objective; ``-J2`` in Stage 2), ``alpha``,
``alpha_loss``, ``entropy`` (batch mean of ``-log pi``), and in Stage 2: ``cos_g1_g2``,
``cos_step_g1`` and ``step_dot_g1`` (of the parameter delta actually applied),
``norm_ratio`` (``||e|| / ||g2||``, in the preconditioned metric for rmsprop; 1 for
unrestricted), ``active`` (the constraint binds; for unrestricted: would bind) and
``restricted_status`` (``"recovery"`` for a ``cert_tolerance`` step). ``cert_policy`` is the
running mean of the policy's certificate ``(1 - gamma) E[min Q1(s, pi(s))]`` on the batches
(Stage 1 and Stage 2), ``recovery`` (``cert_tolerance`` or ``collision_guard`` only) whether
the update ascended J1 alone because ``cert_policy`` had fallen more than ``cert_tolerance``
below its value at the end of Stage 1, or the training episodes' collision rate had risen
more than ``collision_guard`` above its value there; ``step_size`` (``stage2_lr_final``
only) the Stage-2 actor step size of the update. Episode columns are over the last
``log_window`` finished episodes: ``ep_return_r1``, ``ep_return_r2``,
``ep_return_dense``, ``ep_length``, ``success_rate``, ``collision_rate``,
``timeout_rate``. No wall-clock column: two seeded runs give byte-identical logs; timings
go to ``summary.json``.
"""

from __future__ import annotations

import collections
import concurrent.futures
import copy
import csv
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

import safenav
from learners.buffer import Batch, ReplayBuffer
from learners.config import TrainConfig
from learners.networks import Actor, TwinQ, flat_grad
from learners.restricted import dot, norm, preconditioned_restricted_step, restricted_direction
from safenav import OUTCOME_CODES

__all__ = ["LOG_COLUMNS", "Trainer"]

_SUCCESS, _COLLISION, _TIMEOUT = (OUTCOME_CODES[k] for k in ("success", "collision", "timeout"))
_DEMO_STREAM = 271_828  # TrainConfig.stage2_demos: the demo episodes' seeds, (seed, this, i)

LOG_COLUMNS = (
    "update",
    "env_step",
    "stage",
    "q1_loss",
    "q2_loss",
    "actor_loss",
    "alpha",
    "alpha_loss",
    "entropy",
    "q1_mean",
    "q2_mean",
    "certificate_mean",
    "cos_g1_g2",
    "cos_step_g1",
    "norm_ratio",
    "active",
    "step_dot_g1",
    "restricted_status",
    "episodes",
    "ep_return_r1",
    "ep_return_r2",
    "ep_return_dense",
    "ep_length",
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "cert_policy",
    "recovery",
    "step_size",
)


class Trainer:
    """Trains one configuration; see the module docstring for the mathematics."""

    def __init__(
        self,
        config: TrainConfig,
        out_dir: str | Path | None = None,
        *,
        env: Any | None = None,
        progress: bool = True,
        command: str | None = None,
    ) -> None:
        self.cfg = cfg = config
        self.out_dir = None if out_dir is None else Path(out_dir)
        self.progress = progress
        self.command = command
        torch.set_num_threads(cfg.torch_threads)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        # cert_recent's minibatch and action noise: streams of their own, so that the
        # option leaves every other draw of the run where it was.
        self.cert_gen = self.cert_rng = None
        if cfg.cert_recent is not None:
            self.cert_gen = torch.Generator().manual_seed(cfg.seed + 104_729)
            self.cert_rng = np.random.default_rng([cfg.seed, 104_729])
        if env is None:
            env = safenav.make_vec(cfg.env_id, cfg.num_envs, **self._env_options())
        if env.num_envs != cfg.num_envs:
            raise ValueError(f"env has {env.num_envs} rows, TrainConfig.num_envs is {cfg.num_envs}")
        self.env = env
        obs_space, act_space = env.single_observation_space, env.single_action_space
        if len(obs_space.shape) != 1 or len(act_space.shape) != 1:
            raise ValueError("the trainer needs flat (1-D) observation and action spaces")
        if not (np.all(act_space.low == -1.0) and np.all(act_space.high == 1.0)):
            raise ValueError("the trainer needs normalised actions in [-1, 1]^k")
        self.obs_dim, self.act_dim = int(obs_space.shape[0]), int(act_space.shape[0])
        if cfg.action_low is not None and len(cfg.action_low) != self.act_dim:
            raise ValueError(f"TrainConfig.action_low has {len(cfg.action_low)} floors; "
                             f"{cfg.env_id}'s actions have {self.act_dim} dimensions")
        self.action_low = (None if cfg.action_low is None
                           else np.asarray(cfg.action_low, np.float32))
        self.alpha0, self.beta0 = float(env.alpha0), float(env.beta0)

        self.actor = Actor(self.obs_dim, self.act_dim, cfg.actor_hidden, self.gen)
        self.actor_params = list(self.actor.parameters())
        self.q1, self.q1_targ = self._critic_pair()
        needs_q2 = cfg.method != "safety_only"
        self.q2, self.q2_targ = self._critic_pair() if needs_q2 else (None, None)
        self.train_q1 = (
            cfg.method in ("cac", "unrestricted", "safety_only") or cfg.train_safety_critic
        )
        self.actor_opt = torch.optim.Adam(self.actor_params, lr=cfg.actor_lr)
        self.q1_opt = torch.optim.Adam(self.q1.parameters(), lr=cfg.critic_lr)
        self.q2_opt = (
            None if self.q2 is None else torch.optim.Adam(self.q2.parameters(), lr=cfg.critic_lr)
        )
        self.log_alpha = torch.tensor(math.log(cfg.init_alpha), requires_grad=True)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr)
        self.target_entropy = (
            -float(self.act_dim) if cfg.target_entropy is None else float(cfg.target_entropy)
        )
        n_actor = sum(p.numel() for p in self.actor_params)
        self.rms_v = np.zeros(n_actor)  # Stage-2 RMSprop second moment of g2
        self.rms_t = 0
        # Running mean of the policy's certificate (1 - gamma) E[min Q1(s, pi(s))] and its
        # value at the end of Stage 1 (TrainConfig.cert_tolerance).
        self.cert_ema = math.nan
        self.cert_ref = math.nan
        # The training episodes' collision rate at the end of Stage 1 (collision_guard).
        self.collision_ref = math.nan
        self.anneal_start = math.nan  # env step of stage2_anneal_gate's start (NaN: not yet)
        # TrainConfig.stage1_gate: env steps Stage 1 ran beyond its planned end, and the
        # (env step, success) of the training episodes that ended in the gate's window.
        self.stage1_extra = 0
        self._gate_episodes: collections.deque = collections.deque()
        self.stage1_end_rate = math.nan  # the gate's rate when Stage 1 ended
        # TrainConfig.stage2_demos: what the filter's episodes added to the replay.
        self.demo_stats = {"demo_episodes": 0, "demo_env_steps": 0, "demo_goals": 0,
                           "demo_collisions": 0, "demo_s": 0.0}
        self.buffer = ReplayBuffer(min(cfg.buffer_size, cfg.steps + cfg.stage1_gate_max_steps),
                                   self.obs_dim, self.act_dim)

        self.env_step = 0
        self.updates = 0
        self.phase_index = 0
        self._credit = 0.0
        self._episodes: collections.deque = collections.deque(maxlen=cfg.log_window)
        self.n_episodes = 0
        self._ep = {k: np.zeros(cfg.num_envs) for k in ("r1", "r2", "r_dense", "len")}
        self._obs: np.ndarray | None = None
        self.stage2_warm = False
        self.actor_ema: Actor | None = None   # TrainConfig.actor_ema's average, once started
        self.timing = {"collect_s": 0.0, "update_s": 0.0, "solve_s": 0.0}
        self._pool = (  # TrainConfig.update_threads: the worker of _both
            concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="safenav-update")
            if cfg.update_threads == 2 else None
        )

    def _env_options(self) -> dict[str, Any]:
        """The training environment's options (``env_kwargs`` without the trainer's own
        ``reward`` key)."""
        return {k: v for k, v in self.cfg.env_kwargs.items() if k != "reward"}

    def _critic_pair(self) -> tuple[TwinQ, TwinQ]:
        q = TwinQ(self.obs_dim, self.act_dim, self.cfg.critic_hidden, self.gen)
        q_targ = TwinQ(self.obs_dim, self.act_dim, self.cfg.critic_hidden, self.gen)
        q_targ.load_state_dict(q.state_dict())
        q_targ.requires_grad_(False)
        return q, q_targ

    # -- acting -----------------------------------------------------------------------------
    def _noise(self, n: int) -> torch.Tensor:
        return torch.randn(n, self.act_dim, generator=self.gen, dtype=torch.float64)

    @property
    def alpha(self) -> float:
        return self.log_alpha.detach().exp().item()

    def policy_action(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            a, _ = self.actor.sample(torch.from_numpy(obs), self._noise(len(obs)))
        return a.numpy().astype(np.float32)

    # -- collection ---------------------------------------------------------------------------
    def collect(self, random_actions: bool) -> None:
        """One batched environment step into the replay buffer, with episode statistics."""
        t0 = time.perf_counter()
        if self._obs is None:
            self._obs, _ = self.env.reset(seed=self.cfg.seed)
        obs = self._obs
        if random_actions:
            act = self.rng.uniform(-1.0, 1.0, size=(self.cfg.num_envs, self.act_dim))
            act = act.astype(np.float32)
        else:
            act = self.policy_action(obs)
        applied = act if self.action_low is None else np.maximum(act, self.action_low)
        next_obs, _, terminated, truncated, info = self.env.step(applied)
        terminated, truncated = np.asarray(terminated, bool), np.asarray(truncated, bool)
        done = terminated | truncated
        outcome = np.asarray(info["outcome"])
        collision = terminated & (outcome == _COLLISION)
        goal = terminated & (outcome == _SUCCESS)
        if np.any(terminated & ~(collision | goal)):
            raise RuntimeError(
                "an episode terminated without a collision or a goal; the "
                "critics' episode-end semantics would be undefined"
            )
        real_next = (
            np.where(done[:, None], info["final_obs"], next_obs) if np.any(done) else next_obs
        )
        self.buffer.add(
            obs=obs,
            action=act,
            next_obs=real_next,
            r1=info["r1"],
            r2=info["r2"],
            r_dense=info["r_dense"],
            collision=collision,
            goal=goal,
            truncated=truncated & ~terminated,
            l_next=info["l"],
        )
        ep = self._ep
        ep["r1"] += info["r1"]
        ep["r2"] += info["r2"]
        ep["r_dense"] += info["r_dense"]
        ep["len"] += 1
        for i in np.flatnonzero(done):
            self._episodes.append(
                (int(outcome[i]), ep["r1"][i], ep["r2"][i], ep["r_dense"][i], ep["len"][i])
            )
            if self.cfg.stage1_gate is not None and self.phase == "stage1":
                self._gate_episodes.append((self.env_step, int(outcome[i] == _SUCCESS)))
            self.n_episodes += 1
            for v in ep.values():
                v[i] = 0.0
        self._obs = next_obs
        self.env_step += self.cfg.num_envs
        self.timing["collect_s"] += time.perf_counter() - t0

    def collect_demos(self) -> None:
        """``TrainConfig.stage2_demos`` episodes of the ``cbf_qp`` filter into the replay
        (see the option): one copy of the training environment, episode ``i`` seeded from
        ``(seed, i)``; the filter is deterministic, so no random stream of the run moves."""
        import gymnasium as gym

        import controllers

        cfg = self.cfg
        env = gym.make(cfg.env_id, **self._env_options())
        try:
            ctrl = controllers.make("cbf_qp", env)
        except Exception as e:
            raise ValueError(f"TrainConfig.stage2_demos needs the cbf_qp filter on "
                             f"{cfg.env_id}, which failed: {e}") from e
        t0 = time.perf_counter()
        names = ("obs", "action", "next_obs", "r1", "r2", "r_dense", "collision", "goal",
                 "truncated", "l_next")
        for i in range(cfg.stage2_demos):
            seed = int(np.random.SeedSequence([cfg.seed, _DEMO_STREAM, i]).generate_state(1)[0])
            obs, info = env.reset(seed=seed)
            ctrl.reset(seed=seed)
            rows: dict[str, list] = {k: [] for k in names}
            done = False
            while not done:
                act = np.clip(np.asarray(ctrl.act(obs, info), np.float32), -1.0, 1.0)
                if self.action_low is not None:  # the demonstrator obeys the policy's floor
                    act = np.maximum(act, self.action_low)
                next_obs, _, terminated, truncated, info = env.step(act)
                collision = bool(terminated and info["outcome"] == "collision")
                goal = bool(terminated and info["outcome"] == "success")
                if terminated and not (collision or goal):
                    raise RuntimeError("a demo episode terminated without a collision or a "
                                       "goal; the critics' episode-end semantics would be "
                                       "undefined")
                for k, v in zip(names, (obs, act, next_obs, info["r1"], info["r2"],
                                        info["r_dense"], collision, goal,
                                        bool(truncated and not terminated), info["l"]),
                                strict=True):
                    rows[k].append(v)
                done = bool(terminated or truncated)
                obs = next_obs
            self.buffer.add(**{k: np.asarray(v) for k, v in rows.items()})
            st = self.demo_stats
            st["demo_episodes"] += 1
            st["demo_env_steps"] += len(rows["r1"])
            st["demo_goals"] += int(rows["goal"][-1])
            st["demo_collisions"] += int(rows["collision"][-1])
        env.close()
        spent = time.perf_counter() - t0
        self.timing["collect_s"] += spent
        self.demo_stats["demo_s"] += spent

    def episode_stats(self) -> dict[str, float]:
        if not self._episodes:
            nan = math.nan
            return {
                "ep_return_r1": nan,
                "ep_return_r2": nan,
                "ep_return_dense": nan,
                "ep_length": nan,
                "success_rate": nan,
                "collision_rate": nan,
                "timeout_rate": nan,
            }
        e = np.array(self._episodes, dtype=float)
        return {
            "ep_return_r1": e[:, 1].mean(),
            "ep_return_r2": e[:, 2].mean(),
            "ep_return_dense": e[:, 3].mean(),
            "ep_length": e[:, 4].mean(),
            "success_rate": float(np.mean(e[:, 0] == _SUCCESS)),
            "collision_rate": float(np.mean(e[:, 0] == _COLLISION)),
            "timeout_rate": float(np.mean(e[:, 0] == _TIMEOUT)),
        }

    def stage1_gate_rate(self) -> float:
        """``stage1_gate``'s statistic: the success rate of the training episodes that ended
        in the last ``stage1_gate_window`` env steps (NaN when none did)."""
        while (self._gate_episodes
               and self._gate_episodes[0][0] < self.env_step - self.cfg.stage1_gate_window):
            self._gate_episodes.popleft()
        if not self._gate_episodes:
            return math.nan
        return float(np.mean([ok for _, ok in self._gate_episodes]))

    def _extend_stage1(self) -> bool:
        """At (or past) Stage 1's planned end: run one more batched env step of Stage 1?
        Yes while ``stage1_gate``'s rate is below the gate and the extension is under
        ``stage1_gate_max_steps``; the extension is counted in ``stage1_extra``."""
        cfg = self.cfg
        if (cfg.stage1_gate is None or self.phase != "stage1"
                or self.stage1_extra >= cfg.stage1_gate_max_steps):
            return False
        rate = self.stage1_gate_rate()
        if not math.isnan(rate) and rate >= cfg.stage1_gate:
            return False
        self.stage1_extra += cfg.num_envs
        return True

    @property
    def total_steps(self) -> int:
        """The run's env steps: ``steps``, plus Stage 1's extension under ``stage1_gate``."""
        return self.cfg.steps + self.stage1_extra

    def stage2_begin(self) -> int | None:
        """Env step at which Stage 2 starts (planned, plus any Stage-1 extension so far)."""
        start = self.cfg.stage2_start()
        return None if start is None else start + self.stage1_extra

    # -- targets --------------------------------------------------------------------------------
    def _tensors(self, b: Batch) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(v) for k, v in b._asdict().items()}

    def task_reward_and_terminal(self, t: dict[str, torch.Tensor]):
        """The task critic's reward and its value at an absorbing end (module docstring)."""
        g = self.cfg.gamma
        if self.cfg.task_reward == "clf":
            r, v_end = t["r2"], -self.beta0 * t["l_next"] / (1.0 - g)
        else:
            r, v_end = t["r_dense"], torch.zeros_like(t["r_dense"])
        if self.cfg.method == "balanced":
            w = self.cfg.mix_weight
            v1_end = torch.where(t["goal"], 1.0 / (1.0 - g), 0.0)
            r, v_end = w * t["r1"] + (1.0 - w) * r, w * v1_end + (1.0 - w) * v_end
        return r, v_end

    def targets(self, t: dict[str, torch.Tensor],
                next_sample: tuple[torch.Tensor, torch.Tensor] | None = None,
                ) -> tuple[torch.Tensor | None, ...]:
        """``(y1, y2)`` for the safety and task critics (None where not trained);
        ``next_sample``: the actor's ``(action, log-density)`` on ``next_obs`` if already
        drawn (:meth:`_samples`), else drawn here."""
        g = self.cfg.gamma
        y1 = y2 = None
        with torch.no_grad():
            a_next, logp_next = (
                self.actor.sample(t["next_obs"], self._noise(len(t["r1"])))
                if next_sample is None else next_sample
            )
            a1 = (
                self.actor.act_mean(t["next_obs"])
                if self.train_q1 and self.cfg.v1_target_action == "mean"
                else a_next
            )
            train_q2 = self.q2 is not None and self._q2_active()
            q1_next, q2_next = self._both(
                (lambda: self.q1_targ(t["next_obs"], a1)) if self.train_q1 else None,
                (lambda: self.q2_targ(t["next_obs"], a_next)) if train_q2 else None,
            )
            absorbing = t["goal"] | t["collision"]
            if q1_next is not None:
                v1_end = torch.where(t["goal"], 1.0 / (1.0 - g), 0.0)
                y1 = t["r1"] + g * torch.where(absorbing, v1_end, q1_next.min(0).values)
            if q2_next is not None:
                soft = q2_next.min(0).values - self.alpha * logp_next.to(torch.float32)
                r, v_end = self.task_reward_and_terminal(t)
                y2 = r + g * torch.where(absorbing, v_end.to(torch.float32), soft)
        return y1, y2

    def _both(self, first, second) -> tuple[Any, Any]:
        """``(first(), second())``, either callable None for "nothing to do" (None back).
        With ``update_threads = 2`` and both given, ``first`` runs on the worker thread
        while this thread runs ``second``, in torch's grad mode here (thread-local)."""
        if self._pool is None or first is None or second is None:
            return (None if first is None else first()), (None if second is None else second())
        grad = torch.is_grad_enabled()

        def run():
            with torch.set_grad_enabled(grad):
                return first()

        future = self._pool.submit(run)
        try:
            b = second()
        finally:
            concurrent.futures.wait([future])  # never leave the worker running
        return future.result(), b

    def _q2_active(self) -> bool:
        return self.phase in ("stage2", "single")

    # -- updates ----------------------------------------------------------------------------------
    @property
    def phase(self) -> str:
        return self.cfg.stage_steps()[self.phase_index][0]

    def _critic_step(self, q: TwinQ, opt, t, y) -> tuple[float, float]:
        qs = q(t["obs"], t["action"])
        loss = 0.5 * ((qs - y.unsqueeze(0)) ** 2).sum(0).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return loss.item(), qs.detach().mean().item()

    @staticmethod
    def _polyak(net: torch.nn.Module, avg: torch.nn.Module, rate: float) -> None:
        """``avg <- avg + rate * (net - avg)``, parameter by parameter."""
        with torch.no_grad():
            torch._foreach_lerp_(list(avg.parameters()), list(net.parameters()), float(rate))

    def _set_update_threads(self) -> None:
        """``TrainConfig.single_critic_threads`` in a phase that trains one critic, else
        ``torch_threads``; set only when it changes (a switch costs more than it saves
        within one update)."""
        if self.cfg.single_critic_threads is None:
            return
        n = self.cfg.torch_threads if self._two_critics() else self.cfg.single_critic_threads
        if torch.get_num_threads() != n:
            torch.set_num_threads(n)

    def _two_critics(self) -> bool:
        """Whether this phase's update trains both critics (Q1 and Q2)."""
        return self.train_q1 and self.q2 is not None and self._q2_active()

    def _samples(self, t, actor: bool):
        """With ``update_threads = 2``, in a phase that trains both critics: the actor's
        samples on ``next_obs`` (the targets', no graph) and on ``obs`` (the actor step's,
        with its graph), side by side. Both read only the actor, which nothing changes
        before its step, and draw their noise in the order of the sequential update, so
        every value is that update's. Else ``(None, None)``: each is drawn where it is used
        (with one critic, the pair ran no faster side by side in a development timing)."""
        if not actor or self._pool is None or not self._two_critics():
            return None, None
        n = len(t["r1"])
        noise_next, noise = self._noise(n), self._noise(n)

        def on_next():
            with torch.no_grad():
                return self.actor.sample(t["next_obs"], noise_next)

        return self._both(on_next, lambda: self.actor.sample(t["obs"], noise))

    def update(self, actor: bool = True) -> dict[str, Any]:
        """One gradient update of the critics and (unless ``actor=False``) the actor."""
        t0 = time.perf_counter()
        self._set_update_threads()
        t = self._tensors(self.buffer.sample(self.cfg.batch_size, self.rng))
        row: dict[str, Any] = {}
        next_sample, sample = self._samples(t, actor)
        y1, y2 = self.targets(t, next_sample)
        s1, s2 = self._both(
            None if y1 is None else lambda: self._critic_step(self.q1, self.q1_opt, t, y1),
            None if y2 is None else lambda: self._critic_step(self.q2, self.q2_opt, t, y2),
        )
        if s1 is not None:
            row["q1_loss"], row["q1_mean"] = s1
            row["certificate_mean"] = (1.0 - self.cfg.gamma) * row["q1_mean"]
        if s2 is not None:
            row["q2_loss"], row["q2_mean"] = s2
        if actor:
            tc = t if self.cert_rng is None else self._tensors(self.buffer.sample_recent(
                self.cfg.batch_size, self.cfg.cert_recent, self.cert_rng))
            averaging = self.cfg.actor_ema > 0 and (self.phase == "stage2"
                                                    or not self.cfg.two_stage)
            if averaging and self.actor_ema is None:
                self.actor_ema = copy.deepcopy(self.actor)
            if self.phase == "stage2":
                row.update(self._stage2_actor(t, tc, sample))
            else:
                row.update(self._adam_actor(t, tc, sample))
            if averaging:
                self._polyak(self.actor, self.actor_ema, self.cfg.actor_ema)
        if y1 is not None:
            self._polyak(self.q1, self.q1_targ, self.cfg.tau)
        if y2 is not None:
            self._polyak(self.q2, self.q2_targ, self.cfg.tau)
        self.updates += 1
        self.timing["update_s"] += time.perf_counter() - t0
        return row

    def _alpha_step(self, logp: torch.Tensor) -> float:
        loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.alpha_opt.step()
        return loss.item()

    def _cert_sample(self, tc) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The certificate's states (``cert_recent``'s minibatch ``tc``), actions on them
        (noise from the option's own stream) and their log-densities."""
        noise = torch.randn(len(tc["r1"]), self.act_dim, generator=self.cert_gen,
                            dtype=torch.float64)
        return tc["obs"], *self.actor.sample(tc["obs"], noise)

    def _sample(self, t, sample):
        """The actor's ``(action, log-density)`` on ``t["obs"]``: ``sample`` if drawn already
        (:meth:`_samples`), else drawn now."""
        return self.actor.sample(t["obs"], self._noise(len(t["r1"]))) if sample is None else sample

    def _adam_actor(self, t, tc=None, sample=None) -> dict[str, Any]:
        """SAC actor step on Q1 (Stage 1) or Q2 (single-stage); ``tc`` (``cert_recent``)
        holds the states of the tracked certificate, else ``t``; ``sample``: see
        :meth:`_sample`."""
        q = self.q1 if self.phase == "stage1" else self.q2
        a, logp = self._sample(t, sample)
        qmin = q(t["obs"], a).min(0).values.to(torch.float64)
        loss = (self.alpha * logp - qmin).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_opt.step()
        extra = {}
        if self.phase == "stage1":
            if tc is None or tc is t:  # the certificate on the update's own minibatch
                v1 = qmin.detach()
            else:
                with torch.no_grad():
                    s1, a1, _ = self._cert_sample(tc)
                    v1 = self.q1(s1, a1).min(0).values.to(torch.float64)
            extra["cert_policy"] = self._track_certificate(v1)
        return {
            **extra,
            "actor_loss": loss.item(),
            "entropy": -logp.detach().mean().item(),
            "alpha_loss": self._alpha_step(logp),
            "alpha": self.alpha,
        }

    def _track_certificate(self, v1: torch.Tensor) -> float:
        """Fold ``(1 - gamma)`` times the batch statistic (``cert_tail``) of the per-state
        values ``v1 = min Q1(s, pi(s))`` into the running mean ``cert_ema``; return it."""
        tail = self.cfg.cert_tail
        if tail is None:
            j1 = v1.mean().item()
        else:
            n_low = max(1, math.ceil(tail * v1.numel()))
            j1 = torch.topk(v1, n_low, largest=False, sorted=False).values.mean().item()
        c = (1.0 - self.cfg.gamma) * j1
        k = 1.0 / self.cfg.cert_ema_updates
        self.cert_ema = c if math.isnan(self.cert_ema) else (1.0 - k) * self.cert_ema + k * c
        return self.cert_ema

    def _stage2_actor(self, t, tc=None, sample=None) -> dict[str, Any]:
        """Restricted (or, for ``unrestricted``, plain) ascent step on J2 (module docstring);
        J1 and its gradient on ``tc`` (``cert_recent``'s minibatch), else on ``t``;
        ``sample``: see :meth:`_sample`."""
        cfg = self.cfg
        a, logp = self._sample(t, sample)
        s1, a1, logp1 = (t["obs"], a, logp) if tc is None or tc is t else self._cert_sample(tc)
        q1_pi, q2_pi = self._both(lambda: self.q1(s1, a1), lambda: self.q2(t["obs"], a))
        v1 = q1_pi.min(0).values.to(torch.float64)
        j1 = v1.mean()
        j2 = (q2_pi.min(0).values.to(torch.float64) - self.alpha * logp).mean()
        if math.isnan(self.cert_ref):  # the first Stage-2 step: Stage 1's final value
            self.cert_ref = self.cert_ema
        cert_policy = self._track_certificate(v1.detach())
        recovery = (cfg.method == "cac" and cfg.cert_tolerance is not None
                    and cert_policy < self.cert_ref - cfg.cert_tolerance)
        if cfg.collision_guard is not None and self._episodes:
            rate = self.episode_stats()["collision_rate"]
            if math.isnan(self.collision_ref):  # the first Stage-2 step: Stage 1's final rate
                self.collision_ref = rate
            recovery = recovery or rate > self.collision_ref + cfg.collision_guard
        stage1_grads = None  # recovery_step = "stage1": the gradients of Stage 1's objective
        if recovery and cfg.recovery_step == "stage1":
            stage1_grads = torch.autograd.grad((self.alpha * logp1 - v1).mean(),
                                               self.actor_params, retain_graph=True)
        soft_g1 = None  # recovery_step = "j1_entropy": the gradient of J1 + alpha H
        if recovery and cfg.recovery_step == "j1_entropy":
            soft_g1 = flat_grad((v1 - self.alpha * logp1).mean(), self.actor_params,
                                retain_graph=True).numpy()
        # Two backward passes over the shared actor graph: concurrent ones must both keep it.
        shared = self._pool is not None
        g1, g2 = self._both(
            lambda: flat_grad(j1, self.actor_params, retain_graph=True).numpy(),
            lambda: flat_grad(j2, self.actor_params, retain_graph=shared).numpy(),
        )
        # autograd.grad leaves the critics' .grad untouched: this step moves the actor only.
        ts = time.perf_counter()
        precond = None
        if cfg.stage2_step == "rmsprop":
            self.rms_t += 1
            self.rms_v *= cfg.rmsprop_decay
            self.rms_v += (1.0 - cfg.rmsprop_decay) * g2 * g2
            v_hat = self.rms_v / (1.0 - cfg.rmsprop_decay**self.rms_t)
            precond = 1.0 / (np.sqrt(v_hat) + cfg.rmsprop_eps)
        if recovery:
            step = None  # recovery_step = "stage1": Stage 1's Adam step, applied below
            if stage1_grads is None:  # ascend J1 (+ alpha H), as long as an unrestricted task step
                s = np.ones_like(g2) if precond is None else np.sqrt(precond)
                h1 = s * (g1 if soft_g1 is None else soft_g1)
                step = s * h1 * (norm(s * g2) / max(norm(h1), 1e-300))
            active, status, ratio = False, "recovery", math.nan
        elif cfg.method == "cac":
            if precond is None:
                res = restricted_direction(g1, g2, cfg.delta, on_failure="closed_form")
                step = res.e
            else:
                out = preconditioned_restricted_step(
                    g1, g2, precond, cfg.delta, on_failure="closed_form"
                )
                step, res = out.step, out.restricted
            active, status, ratio = res.active, res.status, res.norm_ratio
        else:  # unrestricted: the same optimiser along the plain task gradient
            step = g2 if precond is None else precond * g2
            s = np.ones_like(g2) if precond is None else np.sqrt(precond)
            h1, h2 = s * g1, s * g2  # would the restriction bind, in the step's metric?
            c12 = dot(h1, h2) / max(norm(h1) * norm(h2), 1e-300)
            active, status, ratio = c12 < cfg.delta, "unrestricted", 1.0
        self.timing["solve_s"] += time.perf_counter() - ts
        self._check_anneal_gate()
        lr = self.stage2_step_size()
        with torch.no_grad():
            theta_old = parameters_to_vector(self.actor_params)
            if stage1_grads is None:
                vector_to_parameters(theta_old + lr * torch.from_numpy(step), self.actor_params)
            else:  # Stage 1's update: its Adam (state kept from Stage 1) on its objective
                for p, g in zip(self.actor_params, stage1_grads, strict=True):
                    p.grad = g
                self.actor_opt.step()
                self.actor_opt.zero_grad(set_to_none=True)
            applied = (parameters_to_vector(self.actor_params) - theta_old).numpy()
        n1, n2, ns = (norm(x) for x in (g1, g2, applied))
        step_dot_g1 = dot(applied, g1)
        return {
            "actor_loss": -j2.item(),
            "entropy": -logp.detach().mean().item(),
            "alpha_loss": self._alpha_step(logp),
            "alpha": self.alpha,
            "cos_g1_g2": dot(g1, g2) / (n1 * n2) if n1 * n2 > 0 else math.nan,
            "cos_step_g1": step_dot_g1 / (ns * n1) if ns * n1 > 0 else math.nan,
            "norm_ratio": ratio,
            "active": int(active),
            "step_dot_g1": step_dot_g1,
            "restricted_status": status,
            "cert_policy": cert_policy,
            **({"recovery": int(recovery)}
               if cfg.cert_tolerance is not None or cfg.collision_guard is not None else {}),
            **({"step_size": lr}
               if cfg.stage2_lr_final is not None or cfg.stage2_lr_warmup else {}),
        }

    def _check_anneal_gate(self) -> None:
        """``stage2_anneal_gate``: start the anneal at this env step once the training
        success rate reaches the gate, or ``stage2_anneal_min_steps`` before the end."""
        cfg = self.cfg
        if cfg.stage2_anneal_gate is None or not math.isnan(self.anneal_start):
            return
        deadline = (self.total_steps - cfg.stage2_anneal_min_steps
                    if cfg.stage2_anneal_min_steps else None)
        if deadline is not None and self.env_step >= deadline:
            self.anneal_start = float(self.env_step)
        elif self._episodes and self.episode_stats()["success_rate"] >= cfg.stage2_anneal_gate:
            self.anneal_start = float(self.env_step)

    def stage2_step_size(self) -> float:
        """The Stage-2 actor step size at the current env step: ``stage2_lr``, or with
        ``stage2_lr_final`` the linear interpolation from ``stage2_lr`` at the anneal's
        start to ``stage2_lr_final`` at ``steps``. The anneal starts at Stage 2's first env
        step, or with ``stage2_anneal_gate`` where :meth:`_check_anneal_gate` latched it
        (``stage2_lr`` until then). With ``stage2_lr_warmup`` that value times the ramp
        ``min(1, (env_step - S2) / stage2_lr_warmup)`` from Stage 2's first env step ``S2``.
        A function of the env step and that latch, both in the checkpoint, so a resumed run
        continues the same schedule."""
        cfg = self.cfg
        ramp = 1.0
        if cfg.stage2_lr_warmup:
            ramp = min(max((self.env_step - self.stage2_begin()) / cfg.stage2_lr_warmup, 0.0),
                       1.0)
        return ramp * self._annealed_step_size()

    def _annealed_step_size(self) -> float:
        """:meth:`stage2_step_size` before the warm-up ramp."""
        cfg = self.cfg
        if cfg.stage2_lr_final is None:
            return cfg.stage2_lr
        if cfg.stage2_anneal_gate is None:
            start = self.stage2_begin()
        elif math.isnan(self.anneal_start):
            return cfg.stage2_lr
        else:
            start = int(self.anneal_start)
        end = self.total_steps
        frac = min(max((self.env_step - start) / max(end - start, 1), 0.0), 1.0)
        return cfg.stage2_lr + frac * (cfg.stage2_lr_final - cfg.stage2_lr)

    # -- the loop -------------------------------------------------------------------------------
    def check_stop_at(self, stop_at: int) -> None:
        """Raise ``ValueError`` unless :meth:`train` can pause at ``stop_at`` env steps."""
        if self.out_dir is None:
            raise ValueError("stop_at needs a run directory to write the checkpoint to")
        if not self.env_step < stop_at < self.total_steps:
            raise ValueError(
                f"stop_at = {stop_at} must lie after the run's current env step "
                f"({self.env_step}) and before its end ({self.total_steps} env steps)"
            )

    def train(self, stop_at: int | None = None) -> dict[str, Any]:
        """Run every phase of the configuration; write the log and the checkpoints.

        After :meth:`resume` this continues from the checkpoint's phase and step. With
        ``stop_at`` the run pauses after the batched env step that reaches ``stop_at`` env
        steps: the final files are written as usual, the checkpoint with its replay data, so
        that :meth:`resume` continues it (``stop_at = Stage 1's end`` gives a Stage-2-start
        checkpoint). ``stop_at`` changes nothing the run computes up to there.
        """
        from learners.checkpoint import export_policy, host_info, save_checkpoint

        cfg = self.cfg
        if stop_at is not None:
            self.check_stop_at(stop_at)
        stopped = False

        def paused() -> bool:  # stop_at reached (checked before anything else is computed)
            return stop_at is not None and self.env_step >= stop_at

        log_file = writer = None
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            (self.out_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
            log_file = self._open_log()
            writer = csv.DictWriter(log_file, fieldnames=LOG_COLUMNS, restval="")
            if self.updates == 0:
                writer.writeheader()
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(
                total=cfg.steps,
                initial=self.env_step,
                desc=f"{cfg.method} {cfg.env_id}",
                unit="step",
                mininterval=1.0,
            )
        t_start = time.perf_counter()
        steps_start, updates_start = self.env_step, self.updates
        def next_multiple(every: int) -> float:  # the next multiple of `every` (0: never)
            return (self.env_step // every + 1) * every if every else math.inf

        every, snap = cfg.checkpoint_every, cfg.policy_snapshot_every
        next_ckpt, next_snap = next_multiple(every), next_multiple(snap)
        rows: list[dict[str, Any]] = []
        phases = cfg.stage_steps()
        ends = np.cumsum([n for _, n in phases])
        try:
            for index in range(self.phase_index, len(phases)):
                self.phase_index = index
                phase = phases[index][0]
                first = index == 0
                if paused():  # at a stage boundary, before Stage 2's critic warm-up
                    stopped = True
                    break
                if phase == "stage2" and not self.stage2_warm:
                    if cfg.stage2_demos:
                        self.collect_demos()
                    for _ in range(cfg.stage2_critic_warmup):
                        self._emit(self.update(actor=False), writer, rows)
                    self.stage2_warm = True
                while True:
                    if paused():  # before _extend_stage1, which counts the step it grants
                        stopped = True
                        break
                    if not (self.env_step < ends[self.phase_index] + self.stage1_extra
                            or self._extend_stage1()):
                        break
                    self.collect(first and self.env_step < cfg.learning_starts)
                    if bar is not None:
                        bar.update(cfg.num_envs)
                    if first and self.env_step < min(cfg.learning_starts, ends[0]):
                        continue
                    if self.buffer.size < cfg.batch_size:
                        continue
                    self._credit += cfg.updates_per_step
                    while self._credit >= 1.0:
                        self._credit -= 1.0
                        self._emit(self.update(), writer, rows)
                    if bar is not None and self.updates % 50 == 0:
                        st = self.episode_stats()
                        bar.set_postfix(
                            succ=f"{st['success_rate']:.2f}",
                            coll=f"{st['collision_rate']:.2f}",
                            refresh=False,
                        )
                    if self.out_dir is not None and self.env_step >= next_snap:
                        (self.out_dir / "snapshots").mkdir(exist_ok=True)
                        export_policy(self, self.out_dir / "snapshots"
                                      / f"policy_{self.env_step:09d}.npz", command=self.command)
                        if self.actor_ema is not None:
                            export_policy(self, self.out_dir / "snapshots"
                                          / f"ema_{self.env_step:09d}.npz",
                                          command=self.command, actor=self.actor_ema)
                        next_snap += snap
                    if self.out_dir is not None and self.env_step >= next_ckpt:
                        log_file.flush()
                        save_checkpoint(self, self.out_dir / "checkpoint.pt", replay=True)
                        next_ckpt += every
                if stopped:
                    break
                if phase == "stage1" and cfg.stage1_gate is not None:
                    self.stage1_end_rate = self.stage1_gate_rate()
                    if self.out_dir is not None:
                        export_policy(self, self.out_dir / "policy_stage1.npz",
                                      command=self.command)
        finally:
            if cfg.single_critic_threads is not None:  # back to the run's own setting
                torch.set_num_threads(cfg.torch_threads)
            if bar is not None:
                bar.close()
            if log_file is not None:
                log_file.close()
        wall = time.perf_counter() - t_start
        n_steps, n_updates = self.env_step - steps_start, self.updates - updates_start
        summary = {
            **({"stopped_at": self.env_step} if stopped else {}),
            "env_steps": self.env_step,
            "updates": self.updates,
            "episodes": self.n_episodes,
            "wall_s": wall,
            "env_steps_per_s": n_steps / wall,
            "updates_per_s": n_updates / max(self.timing["update_s"], 1e-12),
            "overall_updates_per_s": n_updates / wall,
            **self.timing,
            **self.episode_stats(),
            **({"stage2_anneal_start": None if math.isnan(self.anneal_start)
                else int(self.anneal_start)} if cfg.stage2_anneal_gate is not None else {}),
            **(self.demo_stats if cfg.stage2_demos else {}),
            **({"stage1_env_steps": self.stage2_begin(),
                "stage1_gate_rate": self.stage1_end_rate}
               if cfg.stage1_gate is not None else {}),
            "host": host_info(),  # what decides the arithmetic: the CPU and torch's kernels
        }
        if self.out_dir is not None:
            # Replay data goes with the final checkpoint whenever intermediate ones carried it,
            # so that checkpoint.pt and replay.npz always describe the same moment.
            # A paused run (stop_at) keeps its replay data to resume from; a run that ends
            # without writing replay data removes any earlier replay.npz (a resumed run's).
            replay = cfg.save_replay or cfg.checkpoint_every > 0 or stopped
            if not replay:
                (self.out_dir / "replay.npz").unlink(missing_ok=True)
            save_checkpoint(self, self.out_dir / "checkpoint.pt", replay=replay)
            export_policy(self, self.out_dir / "policy.npz", command=self.command)
            if self.actor_ema is not None:
                export_policy(self, self.out_dir / "policy_ema.npz", command=self.command,
                              actor=self.actor_ema)
            (self.out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        self.log_rows = rows
        return summary

    def _open_log(self):
        """The per-update log: new, or (after :meth:`resume`) cut back to the checkpoint's
        last update and appended to, so that no update appears twice."""
        path = self.out_dir / "log.csv"
        if self.updates == 0 or not path.exists():
            return open(path, "w", newline="")
        with open(path, newline="") as f:
            kept = [r for r in csv.DictReader(f) if int(r["update"]) <= self.updates]
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=LOG_COLUMNS, restval="")
            w.writeheader()
            w.writerows(kept)
        return open(path, "a", newline="")

    def resume(self, checkpoint: str | Path) -> None:
        """Restore everything a checkpoint holds (networks, optimisers, temperature,
        Stage-2 preconditioner, counters, RNG states, replay data) and continue from there
        with :meth:`train`.

        The environments cannot be restored mid-episode: the resumed run starts fresh
        episodes (seeded from the seed and the step count), so it is reproducible but not
        identical to an uninterrupted run.
        """
        from learners.checkpoint import load_checkpoint, load_replay

        st = load_checkpoint(checkpoint)
        saved = TrainConfig.from_dict(st["config"])
        free = {"steps": self.cfg.steps}
        if not st["stage2_warm"]:  # stage2_demos acts at Stage 2's start, not yet reached
            free["stage2_demos"] = self.cfg.stage2_demos
        if dataclasses.replace(saved, **free) != self.cfg:
            raise ValueError(
                "the checkpoint's config differs from this trainer's (beyond `steps`"
                + ("" if st["stage2_warm"] else " and `stage2_demos`")
                + "); resume with the same configuration"
            )
        extra = int(st.get("stage1_extra", 0))  # stage1_gate's extension of Stage 1
        if st["env_step"] > self.cfg.steps + extra:
            raise ValueError(
                f"the checkpoint is at {st['env_step']} env steps, beyond "
                f"TrainConfig.steps = {self.cfg.steps}"
                + (f" plus Stage 1's extension of {extra}" if extra else "")
            )
        finished = st["phase_index"]  # the stages before this one are over
        if saved.stage_steps()[:finished] != self.cfg.stage_steps()[:finished]:
            raise ValueError("changing `steps` would move a stage boundary already passed")
        self.actor.load_state_dict(st["actor"])
        if st.get("actor_ema") is not None:
            self.actor_ema = copy.deepcopy(self.actor)
            self.actor_ema.load_state_dict(st["actor_ema"])
        self.q1.load_state_dict(st["q1"])
        self.q1_targ.load_state_dict(st["q1_targ"])
        self.actor_opt.load_state_dict(st["actor_opt"])
        self.q1_opt.load_state_dict(st["q1_opt"])
        if self.q2 is not None:
            self.q2.load_state_dict(st["q2"])
            self.q2_targ.load_state_dict(st["q2_targ"])
            self.q2_opt.load_state_dict(st["q2_opt"])
        with torch.no_grad():
            self.log_alpha.copy_(st["log_alpha"])
        self.alpha_opt.load_state_dict(st["alpha_opt"])
        self.rms_v = st["rms_v"].numpy().copy()
        self.rms_t = int(st["rms_t"])
        self.cert_ema = float(st.get("cert_ema", math.nan))
        self.cert_ref = float(st.get("cert_ref", math.nan))
        self.collision_ref = float(st.get("collision_ref", math.nan))
        self.anneal_start = float(st.get("anneal_start", math.nan))
        self.stage1_extra = extra
        self.stage1_end_rate = float(st.get("stage1_end_rate", math.nan))
        self.demo_stats.update(st.get("demo_stats", {}))
        self._gate_episodes.clear()
        self._gate_episodes.extend((int(a), int(b)) for a, b in st.get("gate_episodes", []))
        self.env_step, self.updates = int(st["env_step"]), int(st["updates"])
        self.phase_index, self.n_episodes = int(st["phase_index"]), int(st["n_episodes"])
        self.stage2_warm = bool(st["stage2_warm"])
        self._credit = float(st["credit"])
        self._episodes.clear()
        self._episodes.extend(tuple(e) for e in st["recent_episodes"])
        self.gen.set_state(st["torch_generator"])
        self.rng.bit_generator.state = json.loads(st["numpy_generator"])
        if self.cert_gen is not None:
            cert_torch, cert_numpy = st["cert_generators"]
            self.cert_gen.set_state(cert_torch)
            self.cert_rng.bit_generator.state = json.loads(cert_numpy)
        ckpt = Path(checkpoint)
        load_replay(self.buffer, (ckpt if ckpt.is_dir() else ckpt.parent) / "replay.npz")
        if self.buffer.size != st["replay_size"]:
            raise ValueError("replay.npz does not belong to this checkpoint (its size differs)")
        self._obs, _ = self.env.reset(seed=self.cfg.seed + 7919 * (self.env_step + 1))
        for v in self._ep.values():
            v[:] = 0.0

    def _emit(self, row: dict[str, Any], writer, rows: list) -> None:
        row.update(
            update=self.updates,
            env_step=self.env_step,
            stage=self.phase,
            episodes=self.n_episodes,
            **self.episode_stats(),
        )
        if "alpha" not in row:
            row["alpha"] = self.alpha
        if writer is not None:
            writer.writerow(row)
        else:
            rows.append(row)
