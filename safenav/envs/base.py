"""One simulation core for the single and the batched environments.

A :class:`BatchSim` advances ``n`` independent episodes at once with numpy. It knows the
world (dynamics, barrier, CLF, sensing, observation); :class:`SafeEnv` (a
``gymnasium.Env``, ``n = 1``) and :class:`SafeVectorEnv` (a ``gymnasium.vector.VectorEnv``
with same-step autoreset) only add the episode bookkeeping that is common to every task:
rewards (DESIGN.md §1), outcomes and the time limit. Both paths therefore produce the
same numbers by construction.

Episode ends (DESIGN.md §1):

- ``collision`` — the robot touched an obstacle or wall (CartPole: left its bounds);
  *terminated*, absorbing and unsafe;
- ``success`` — the goal was reached; *terminated*, absorbing and safe (tasks without an
  absorbing goal, such as CartPole, grade success at the time limit instead);
- ``timeout`` — the time limit; *truncated*, not terminal.

Rewards, all in ``info`` whatever the reward mode: ``r1`` (Eq. 1), ``r2`` (Eq. 2) and
``r_dense``, a dense task reward (progress ``l(s) - l(s')`` per metre, plus ``goal_bonus``
on success, minus ``collision_penalty`` on collision, minus ``step_cost`` per step).
The reward returned by ``step`` is selected by ``reward``: ``"safety"`` (r1), ``"task"``
(r2), ``"mix"`` (``mix_weight * r1 + (1 - mix_weight) * r2``, the naive balanced reward)
or ``"dense"``.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from safenav.barriers import check_decay, safety_reward, task_reward

__all__ = ["OUTCOMES", "OUTCOME_CODES", "BatchSim", "EnvConfig", "SafeEnv", "SafeVectorEnv",
           "StepBatch", "configure"]

OUTCOMES = ("running", "success", "collision", "timeout")
OUTCOME_CODES = {name: i for i, name in enumerate(OUTCOMES)}
REWARD_MODES = ("safety", "task", "mix", "dense")


@dataclass(frozen=True)
class EnvConfig:
    """Settings every safenav task shares (episode, rewards)."""

    max_steps: int = 300
    """Time limit in steps; reaching it truncates the episode."""
    alpha0: float = 0.1
    """CBF decay in (0, 1): the condition is h(s') >= (1 - alpha0) h(s)."""
    beta0: float = 0.1
    """CLF decay in (0, 1) of the task reward, Eq. (2)."""
    reward: str = "dense"
    """Reward returned by step(): 'safety' (r1), 'task' (r2), 'mix' or 'dense'."""
    mix_weight: float = 0.5
    """Weight of r1 in the 'mix' reward: w * r1 + (1 - w) * r2."""
    goal_bonus: float = 10.0
    """Dense reward: bonus on success."""
    collision_penalty: float = 10.0
    """Dense reward: penalty on collision."""
    step_cost: float = 0.01
    """Dense reward: cost per step."""

    def __post_init__(self) -> None:
        check_decay(self.alpha0, "alpha0")
        check_decay(self.beta0, "beta0")
        if self.reward not in REWARD_MODES:
            raise ValueError(f"reward must be one of {REWARD_MODES}, got {self.reward!r}")
        if not 0.0 <= self.mix_weight <= 1.0:
            raise ValueError(f"mix_weight must lie in [0, 1], got {self.mix_weight}")
        if int(self.max_steps) != self.max_steps or self.max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {self.max_steps}")
        for name in ("goal_bonus", "collision_penalty", "step_cost"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


def configure(default: EnvConfig, config: EnvConfig | None, overrides: dict[str, Any]):
    """``config`` (or ``default``) with keyword ``overrides``; unknown keys are an error."""
    base = default if config is None else config
    if not isinstance(base, type(default)):
        raise TypeError(f"config must be a {type(default).__name__}, got {type(base).__name__}")
    known = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(
            f"unknown option(s) {unknown} for {type(base).__name__}; known: {sorted(known)}"
        )
    if not overrides:
        return base
    fields = dict(overrides)
    for k, v in overrides.items():
        # A dict for a dataclass-valued field (e.g. sensor={"fov": ...}) replaces those of
        # its fields and keeps the rest of the current value.
        current = getattr(base, k)
        if isinstance(v, dict) and dataclasses.is_dataclass(current):
            sub = {f.name for f in dataclasses.fields(current)}
            bad = sorted(set(v) - sub)
            if bad:
                raise ValueError(f"unknown option(s) {bad} for {k} "
                                 f"({type(current).__name__}); known: {sorted(sub)}")
            fields[k] = dataclasses.replace(current, **v)
    return dataclasses.replace(base, **fields)


class StepBatch(dict):
    """What :meth:`BatchSim.step` returns: arrays ``(n,)`` keyed by name."""


class BatchSim(ABC):
    """``n`` independent episodes of one task, stepped together with numpy.

    Subclasses own the world; they must fill, for every row: ``states (n, state_dim)``,
    ``h (n,)``, ``l (n,)``, ``clearance (n,)`` after :meth:`reset_rows` and :meth:`step`.
    """

    goal_absorbing: ClassVar[bool] = True
    """True: reaching the goal ends the episode. False: success is graded at the time limit."""

    def __init__(self, config: EnvConfig, n: int) -> None:
        self.config = config
        self.n = int(n)
        self.steps = np.zeros(self.n, dtype=np.int64)

    observation_space: gym.spaces.Box
    action_space: gym.spaces.Box
    states: np.ndarray
    h: np.ndarray
    l: np.ndarray
    clearance: np.ndarray

    def reset_rows(self, rows: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """Start new episodes in ``rows``, drawing everything from the matching ``rngs``."""
        self.steps[rows] = 0
        self.start_rows(rows, rngs)

    @abstractmethod
    def start_rows(self, rows: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """Task-specific part of :meth:`reset_rows`."""

    @abstractmethod
    def apply(self, actions: np.ndarray) -> np.ndarray:
        """Advance every row one step under normalised ``actions``; return the goal flags.

        Must update ``states, h, l, clearance``; a row is in collision iff ``clearance < 0``.
        """

    @abstractmethod
    def observe(self, rng: np.random.Generator | None, rows=None) -> np.ndarray:
        """Observations ``(len(rows), obs_dim)`` float32 inside ``observation_space``.

        ``rows=None`` means every row; ``rng=None`` means noise-free sensing.
        """

    @abstractmethod
    def set_state(self, i: int, state: np.ndarray) -> None:
        """Put row ``i`` at the full ``state`` (velocity features at rest) and update h, l."""

    def probe(self, i: int, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free observations, clearances and ``h`` of row ``i`` at each of ``states``.

        The row's episode is restored afterwards (every array attribute is saved).
        """
        saved = {k: v.copy() for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        obs, clear, h = [], [], []
        try:
            for x in np.atleast_2d(np.asarray(states, dtype=float)):
                self.set_state(i, x)
                obs.append(self.observe(None, rows=np.array([i]))[0])
                clear.append(self.clearance[i])
                h.append(self.h[i])
        finally:
            for k, v in saved.items():
                getattr(self, k)[...] = v
        return np.stack(obs), np.asarray(clear), np.asarray(h)

    @abstractmethod
    def goal_reached(self) -> np.ndarray:
        """Rows whose robot is within the goal tolerance."""

    # What a single environment publishes for row ``i`` (see :class:`SafeEnv`).
    @abstractmethod
    def episode_model(self, i: int): ...

    @abstractmethod
    def episode_barrier(self, i: int): ...

    @abstractmethod
    def episode_clf(self, i: int): ...

    @abstractmethod
    def episode_scene(self, i: int): ...

    @abstractmethod
    def shortest_path_length(self, i: int) -> float: ...

    @abstractmethod
    def action_to_control(self, a: np.ndarray) -> np.ndarray: ...

    @abstractmethod
    def control_to_action(self, u: np.ndarray) -> np.ndarray: ...

    @abstractmethod
    def render(self, i: int, trace: np.ndarray) -> np.ndarray: ...

    def check_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions, dtype=float)
        shape = (self.n, *self.action_space.shape)
        if a.shape != shape:
            try:
                a = a.reshape(shape)
            except ValueError:
                raise ValueError(f"action must have shape {shape[1:]} per environment, "
                                 f"got array of shape {np.shape(actions)}") from None
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite (no NaN or inf), got {np.asarray(actions)}")
        return np.clip(a, self.action_space.low, self.action_space.high)

    def step(self, actions) -> StepBatch:
        """One step of every row with rewards and episode ends (no reset)."""
        cfg = self.config
        a = self.check_actions(actions)
        h_prev, l_prev = self.h.copy(), self.l.copy()
        self.apply(a)
        self.steps += 1
        collision = self.clearance < 0.0
        at_goal = self.goal_reached() & ~collision
        at_limit = self.steps >= cfg.max_steps
        success = at_goal if self.goal_absorbing else at_goal & at_limit
        terminated = collision | (success if self.goal_absorbing else False)
        truncated = ~terminated & at_limit
        outcome = np.zeros(self.n, dtype=np.int64)
        outcome[success] = OUTCOME_CODES["success"]
        outcome[collision] = OUTCOME_CODES["collision"]
        outcome[truncated & ~success] = OUTCOME_CODES["timeout"]
        r1 = np.asarray(safety_reward(self.h, h_prev, cfg.alpha0), dtype=float).reshape(self.n)
        r2 = np.asarray(task_reward(self.l, l_prev, cfg.beta0), dtype=float).reshape(self.n)
        r_dense = (l_prev - self.l) - cfg.step_cost + cfg.goal_bonus * success \
            - cfg.collision_penalty * collision
        reward = {"safety": r1, "task": r2, "dense": r_dense,
                  "mix": cfg.mix_weight * r1 + (1.0 - cfg.mix_weight) * r2}[cfg.reward]
        return StepBatch(
            reward=reward, terminated=terminated, truncated=truncated, outcome=outcome,
            r1=r1, r2=r2, r_dense=r_dense, h=self.h.copy(), l=self.l.copy(),
            h_prev=h_prev, clearance=self.clearance.copy(),
            cbf_ok=self.h + (cfg.alpha0 - 1.0) * h_prev >= 0.0,
        )


class SafeEnv(gym.Env):
    """A single safenav episode as a ``gymnasium.Env`` (a :class:`BatchSim` with n = 1).

    ``info`` carries ``state`` (the true state), ``h``, ``l``, ``r1``, ``r2``, ``r_dense``,
    ``clearance``, ``cbf_ok`` and ``outcome`` (one of :data:`OUTCOMES`). Model-based
    controllers read ``env.unwrapped.model``, ``.barrier``, ``.clf`` and ``.scene`` — the
    objects of the *current* episode, replaced at every reset.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 10}
    sim_class: ClassVar[type[BatchSim]]
    default_config: ClassVar[EnvConfig]

    def __init__(self, render_mode: str | None = None, config: EnvConfig | None = None,
                 **overrides: Any) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        self.config = configure(self.default_config, config, overrides)
        self.render_mode = render_mode
        self.sim = self.sim_class(self.config, 1)
        self.observation_space = self.sim.observation_space
        self.action_space = self.sim.action_space
        self._trace: list[np.ndarray] = []
        self._outcome = "running"

    # -- what model-based controllers read ----------------------------------------------
    @property
    def alpha0(self) -> float:
        return self.config.alpha0

    @property
    def beta0(self) -> float:
        return self.config.beta0

    @property
    def model(self):
        return self.sim.episode_model(0)

    @property
    def barrier(self):
        return self.sim.episode_barrier(0)

    @property
    def clf(self):
        return self.sim.episode_clf(0)

    @property
    def scene(self):
        return self.sim.episode_scene(0)

    @property
    def state(self) -> np.ndarray:
        return self.sim.states[0].copy()

    def action_to_control(self, action) -> np.ndarray:
        """Map a normalised action in [-1, 1]^m to the physical control."""
        return self.sim.action_to_control(np.asarray(action, dtype=float))

    def control_to_action(self, control) -> np.ndarray:
        """Map a physical control to the normalised action (clipped to [-1, 1])."""
        return self.sim.control_to_action(np.asarray(control, dtype=float))

    def shortest_path_length(self) -> float:
        return self.sim.shortest_path_length(0)

    def probe(self, states) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free ``(observations, clearances, h)`` with the robot at each full state in
        ``states`` (velocity features at rest) in the current scene; the episode is untouched.

        This is how certificate heatmaps evaluate ``c(s)`` over the workspace.
        """
        return self.sim.probe(0, states)

    # -- gymnasium API ------------------------------------------------------------------
    def _info(self, extra: dict | None = None) -> dict:
        info = {"state": self.state, "h": float(self.sim.h[0]), "l": float(self.sim.l[0]),
                "clearance": float(self.sim.clearance[0]), "outcome": self._outcome}
        if extra:
            info.update(extra)
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.sim.reset_rows(np.array([0]), [self.np_random])
        self._outcome = "running"
        self._trace = [self.sim.states[0].copy()]
        return self.sim.observe(self.np_random)[0], self._info()

    def step(self, action):
        out = self.sim.step(np.asarray(action, dtype=float)[None])
        self._outcome = OUTCOMES[int(out["outcome"][0])]
        self._trace.append(self.sim.states[0].copy())
        info = self._info({k: float(out[k][0]) for k in ("r1", "r2", "r_dense", "h_prev")})
        info["cbf_ok"] = bool(out["cbf_ok"][0])
        return (self.sim.observe(self.np_random)[0], float(out["reward"][0]),
                bool(out["terminated"][0]), bool(out["truncated"][0]), info)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self.sim.render(0, np.array(self._trace))


class SafeVectorEnv(VectorEnv):
    """``num_envs`` episodes stepped together, with same-step autoreset.

    When a row's episode ends, ``step`` returns the *new* episode's first observation in
    that row and the finished episode's last one in ``info["final_obs"]``. ``info`` holds
    arrays ``(num_envs,)``: ``r1, r2, r_dense, h, h_prev, l, clearance, cbf_ok`` and
    ``outcome`` (codes of :data:`OUTCOME_CODES`) of the transition just taken.

    Row ``i`` of ``reset(seed=s)`` draws its episodes from the generator that
    ``SafeEnv.reset(seed=s + i)`` uses, so with noise-free sensing row ``i`` reproduces the
    single environment exactly. Sensor noise comes from one batch-level generator.
    """

    metadata: ClassVar[dict] = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, sim_class: type[BatchSim], config: EnvConfig, num_envs: int) -> None:
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs}")
        self.config = config
        self.num_envs = int(num_envs)
        self.sim = sim_class(config, self.num_envs)
        self.single_observation_space = self.sim.observation_space
        self.single_action_space = self.sim.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator] | None = None
        self._noise_rng: np.random.Generator | None = None

    @property
    def alpha0(self) -> float:
        return self.config.alpha0

    @property
    def beta0(self) -> float:
        return self.config.beta0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None and self._rngs is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0] >> 1)
        if seed is not None:
            self._rngs = [seeding.np_random(int(seed) + i)[0] for i in range(self.num_envs)]
            self._noise_rng = np.random.default_rng([int(seed), 0x5AFE])
        self.sim.reset_rows(np.arange(self.num_envs), self._rngs)
        obs = self.sim.observe(self._noise_rng)
        return obs, {"outcome": np.zeros(self.num_envs, dtype=np.int64)}

    def step(self, actions):
        out = self.sim.step(actions)
        done = out["terminated"] | out["truncated"]
        obs = self.sim.observe(self._noise_rng)
        info = {k: out[k] for k in ("r1", "r2", "r_dense", "h", "h_prev", "l", "clearance",
                                    "cbf_ok", "outcome")}
        info["final_obs"] = obs
        info["_final_obs"] = done
        if np.any(done):
            rows = np.flatnonzero(done)
            info["final_obs"] = obs.copy()
            self.sim.reset_rows(rows, [self._rngs[i] for i in rows])
            obs[rows] = self.sim.observe(self._noise_rng, rows)
        return obs, out["reward"], out["terminated"], out["truncated"], info
