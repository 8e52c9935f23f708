"""Training configuration: one frozen dataclass for every method.

The five methods are configurations of one trainer (:mod:`learners.trainer`), not copies
of it:

=================  ==========================================================================
``cac``            Stage 1 (actor on the safety objective J1) then Stage 2 (task critic,
                   actor stepped along Eq. (3)'s restricted direction).
``safety_only``    Stage 1 only.
``goal_only``      Plain SAC on the task reward (``task_reward``).
``balanced``       Plain SAC on the naive mix ``w r1 + (1 - w) r_task``, ``w = mix_weight``.
``unrestricted``   Stage 1 then Stage 2 stepping along the plain task gradient (the same
                   optimiser and step size as ``cac``: only the restriction differs).
=================  ==========================================================================

Every method trains the safety critic Q1 on ``r1`` alone, so every checkpoint carries a
certificate ``c(s) = (1 - gamma) V1(s)`` of its own policy for the calibration study.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["METHODS", "TrainConfig"]

METHODS = ("cac", "safety_only", "goal_only", "balanced", "unrestricted")
TWO_STAGE = ("cac", "unrestricted")


def _plain(value: Any) -> Any:
    """``value`` with dataclass instances as dicts and numpy scalars as Python numbers."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_plain(v) for v in value)
    if isinstance(value, np.generic):
        return value.item()
    return value


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on; written beside every result."""

    env_id: str = "safenav/Nav2D-v0"
    """Registered gymnasium id of the environment."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Options passed to the environment (e.g. max_steps, alpha0); the reward option is ignored."""
    eval_env_kwargs: dict[str, Any] | None = None
    """The options the trained policy is evaluated with, where they differ from
    ``env_kwargs`` (a study's training-only options, e.g. exploring starts, are in
    ``env_kwargs`` only); None: the same as ``env_kwargs``. Training ignores it;
    ``studies.select`` validates the run's snapshots on this environment."""
    method: str = "cac"
    """One of cac, safety_only, goal_only, balanced, unrestricted."""
    seed: int = 0
    """Seeds torch (through generators), numpy and the environments."""
    steps: int = 200_000
    """Environment steps in total (all stages, all parallel environments)."""
    stage1_fraction: float = 0.5
    """Two-stage methods: the fraction of `steps` spent in Stage 1."""
    stage1_gate: float | None = None
    """Two-stage methods: end Stage 1 on progress toward the goal, not on the clock alone.

    None (the default): Stage 1 ends after ``stage1_fraction * steps`` env steps. A rate
    ``s`` in (0, 1]: at that point Stage 1 goes on, one batched env step at a time, while
    the success rate of the training episodes that ended in the last
    ``stage1_gate_window`` env steps is below ``s``, for at most ``stage1_gate_max_steps``
    more env steps. Stage 2 then runs its planned ``steps - stage1_fraction * steps`` env
    steps, so the run grows by the extension (its anneal, guards and deadlines all move
    with it). Stage 1's reward has no goal term, so a Stage-1 policy reaches the goal only
    on the way somewhere safe; this asks Stage 1 to end in a policy that sometimes does.
    The extension and the rate it ended on are in ``summary.json`` (``stage1_env_steps``,
    ``stage1_gate_rate``) and the checkpoint; the policy at Stage 1's end is written as
    ``policy_stage1.npz``."""
    stage1_gate_window: int = 150_000
    """With ``stage1_gate``: env steps over which its success rate is measured."""
    stage1_gate_max_steps: int = 0
    """With ``stage1_gate``: the most env steps Stage 1 may run beyond its planned end."""
    num_envs: int = 8
    """Parallel environments in the batched collector."""
    updates_per_step: float = 2.0
    """Gradient updates per batched environment step (UTD ratio = this / num_envs)."""
    batch_size: int = 256
    """Minibatch size of every update."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (capped at `steps`; preallocated)."""
    learning_starts: int = 5_000
    """Uniform-random actions for the first this many environment steps of the first stage."""
    gamma: float = 0.99
    """Discount of every critic; the certificate lives in (0, 1] as (1 - gamma) V1."""
    tau: float = 0.005
    """Polyak factor of the target critics."""
    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the tanh-Gaussian actor (the paper: 2 x 256)."""
    critic_hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden layer widths of each twin critic (the paper: 3 x 256)."""
    action_low: tuple[float, ...] | None = None
    """Per-dimension floor of the actions the policy sends to the environment, in the
    normalised action space (None: none, the full ``[-1, 1]^k``). A policy action ``a`` is
    applied as ``max(a, action_low)``; the replay keeps ``a`` itself, so the critics learn
    ``Q(s, a)`` of the policy's own actions, flat below the floor, and the actor's gradient
    through them is exact. Every deployment path applies the same floor: ``policy.npz``
    records it (``controllers.policy``), and the stochastic actor and the certificate filter
    of ``learners.deploy`` read it from the checkpoint's config. On AUV2D, ``[0.0, -1.0]``
    is forward-only thrust: the vehicle still brakes by its drag and turns on the spot, and
    cannot back into what its forward sonar does not see (docs/auv2d_experiments.md,
    "Forward-only thrust")."""
    actor_lr: float = 3e-4
    """Adam step size of the actor in single-stage training and in Stage 1."""
    critic_lr: float = 3e-4
    """Adam step size of the critics."""
    alpha_lr: float = 3e-4
    """Adam step size of the entropy temperature log(alpha)."""
    init_alpha: float = 0.2
    """Initial entropy temperature."""
    target_entropy: float | None = None
    """Entropy target of the temperature tuning; None means -(action dimension)."""
    v1_target_action: str = "sample"
    """Action a' in Q1's target: 'sample' (a' ~ pi, V1 of the trained policy) or 'mean'."""
    task_reward: str = "clf"
    """Task reward of Q2: 'clf' (Eq. 2, r2) or 'dense' (r_dense)."""
    mix_weight: float = 0.5
    """balanced: the weight w of r1 in w * r1 + (1 - w) * r_task."""
    delta: float = 0.0
    """Stage 2: the enhancement cos(step, g1) >= delta in the step's metric; 0 is Eq. (3)."""
    cert_tolerance: float | None = None
    """Stage 2 (cac): a guard on the certificate over many steps (a CRPO-style switch, Xu
    et al. 2021). ``c_pi``, the running mean (``cert_ema_updates``) of the policy's
    certificate ``(1 - gamma) E_batch[min Q1(s, pi(s))]``, is tracked from Stage 1 on; while
    ``c_pi`` is more than ``cert_tolerance`` below its value at the end of Stage 1, the
    actor step ascends J1 alone (the preconditioned ``g1``, scaled to the length of an
    unrestricted task step) instead of Eq. (3). None (the default) is the paper's Eq. (3)."""
    cert_ema_updates: int = 500
    """Time constant, in updates, of the running mean ``c_pi`` of ``cert_tolerance``."""
    collision_guard: float | None = None
    """Stage 2 (cac): a guard on what the training episodes show, beside the certificate's.

    While the collision rate of the last ``log_window`` training episodes exceeds its value
    at the end of Stage 1 by more than ``collision_guard``, the actor step ascends J1 alone,
    as ``cert_tolerance``'s recovery step does (the two guards share the step and the
    ``recovery`` column). The certificate guard watches the critic's estimate; this one
    watches the outcome the certificate is meant to bound, so it acts when the critic misses
    a rise in collisions. None (the default) is off."""
    recovery_step: str = "j1"
    """The guards' recovery step (``cert_tolerance``, ``collision_guard``).

    ``"j1"`` (the default): ascend J1 alone, ``P g1`` scaled to the length of an
    unrestricted task step in the RMSprop metric (no entropy term). ``"stage1"``: take
    Stage 1's update instead, Adam (its state kept from Stage 1, ``actor_lr``) on Stage 1's
    objective ``alpha log pi - min Q1`` on the certificate's minibatch, so the entropy term
    keeps the policy from saturating while it recovers. ``"j1_entropy"``: the ``"j1"`` step
    (the RMSprop metric, the task step's length) along the gradient of Stage 1's objective,
    ``E[min Q1 - alpha log pi]`` on the certificate's minibatch, with the temperature that
    keeps adapting to the target entropy: the entropy term of ``"stage1"`` without its
    optimiser and step size."""
    cert_tail: float | None = None
    """Guard statistic: None (batch mean) or q in (0, 1) (mean of the lowest share q).

    ``c_pi`` tracks, by default, the batch mean of ``min Q1(s, pi(s))``; with a fraction
    ``q`` it tracks the mean of the batch's lowest ``ceil(q * batch_size)`` values (the
    lower-tail CVaR_q), which weighs the states nearest an unsafe end, where a collision
    starts, more than the mean over the whole replay does. The guard (``cert_tolerance``)
    and the logged ``cert_policy`` then use that statistic."""
    cert_recent: int | None = None
    """The certificate's states: None (the update's replay minibatch) or a window ``w``.

    Eq. (3) protects ``J1``, an expectation over the states the *current* policy visits,
    but a uniform replay minibatch mixes in states of much older policies (early in Stage 2,
    mostly Stage 1's). With ``w`` set, every actor update also draws a second minibatch
    (``batch_size`` rows) uniformly from the ``w`` most recently collected transitions:
    Stage 2's ``g1`` (the gradient Eq. (3) keeps non-negative, and the guards' recovery
    step) and ``cert_policy`` (the statistic ``cert_tolerance`` watches, from Stage 1 on)
    are computed on it, while ``g2`` and the critics keep the uniform minibatch. The
    second minibatch and its action noise come from their own random streams, so Stage 1
    trains exactly as without the option (only the logged ``cert_policy`` differs)."""
    stage2_step: str = "rmsprop"
    """Stage-2 actor step: 'rmsprop' (Eq. (3) in a diagonal RMSprop metric) or 'sgd'."""
    stage2_lr: float = 3e-4
    """Stage-2 actor step size (theta += lr * step)."""
    stage2_lr_final: float | None = None
    """Stage 2: anneal the actor step size linearly in env steps, from ``stage2_lr`` where
    Stage 2 starts to this value at the run's last env step (None: constant ``stage2_lr``).
    The RMSprop step's length per coordinate does not shrink as the task gradient does, so
    a constant step size keeps the policy moving to the end; annealing it lets the final
    policy settle (cf. the linear step-size annealing of PPO's reference implementation)."""
    stage2_anneal_gate: float | None = None
    """Stage 2 with ``stage2_lr_final``: start the anneal on progress, not on the clock.

    None (the default) anneals from Stage 2's first env step. A rate ``s`` in (0, 1] holds
    the step size at ``stage2_lr`` until the training success rate over the last
    ``log_window`` episodes first reaches ``s`` (or ``stage2_anneal_min_steps`` before the
    run's end, whichever comes first), then anneals linearly from there to
    ``stage2_lr_final`` at the last env step. A run slow to leave Stage 1's waiting
    behaviour then keeps the full step for as long as it needs it, where the clock-driven
    anneal would shrink it; the env step at which the anneal started is in ``summary.json``
    (``stage2_anneal_start``) and the checkpoint."""
    stage2_anneal_min_steps: int = 0
    """With ``stage2_anneal_gate``: the anneal starts at the latest this many env steps
    before the run's end, so that it always lasts at least that long (0: only the gate
    starts it, and a run that never reaches the gate ends at ``stage2_lr``)."""
    stage2_lr_warmup: int = 0
    """Stage 2: ramp the actor step size linearly from 0 at Stage 2's first env step to
    its schedule's value (``stage2_lr``, or the ``stage2_lr_final`` anneal) over this many
    env steps (0: no ramp, the full step from the first update). RMSprop's step has about
    the same length per coordinate however noisy the task gradient is, and Stage 2's
    first actor steps follow a task critic trained for ``stage2_critic_warmup`` updates on
    Stage-1 data only; the ramp keeps those first steps short while both critics learn
    from the new policy's transitions (cf. the learning-rate warm-up of adaptive
    optimisers). Logged as ``step_size``."""
    stage2_demos: int = 0
    """Two-stage methods: episodes of the ``cbf_qp`` filter that Stage 2 starts from (0: none).

    Stage 1's reward has no goal term, so its replay data holds few transitions that reach
    the goal, and how few differs between seeds (docs/auv2d_experiments.md, "What separates
    a failing seed"). With ``n > 0``, right before the task critic's warm-up, Stage 2 runs
    ``n`` episodes of the CBF-QP filter over the nominal go-to-goal controller
    (``controllers.make("cbf_qp", env)``: the exact model and state, privileged as a
    demonstrator may be) in one copy of the training environment (``gym.make(env_id,
    **env_kwargs)``, on episode seeds of their own) and adds their transitions, with the
    environment's own rewards and episode ends, to the replay. Nothing imitates them: they
    reach the actor only as states of its minibatches and through the critics' TD targets.
    Their env steps are not counted in ``env_step`` (Stage 2's schedule is unchanged) but
    reported in ``summary.json`` (``demo_env_steps``, ``demo_goals``,
    ``demo_collisions``, and ``demo_s``, their wall time). The filter draws no random
    numbers, so the run's random streams are those of the same run without demos. A
    checkpoint taken before Stage 2's warm-up (``--stop-at`` Stage 1's end) may be resumed
    with a different value."""
    rmsprop_decay: float = 0.99
    """Stage 2, rmsprop: decay of the running mean of the squared task gradient."""
    rmsprop_eps: float = 1e-8
    """Stage 2, rmsprop: epsilon in the preconditioner 1 / (sqrt(v) + eps)."""
    stage2_critic_warmup: int = 1_000
    """Stage 2: task-critic updates on Stage-1 data before the first actor step."""
    train_safety_critic: bool = True
    """Single-stage methods: also train Q1 on r1 (for their certificate; the actor ignores it)."""
    log_window: int = 100
    """Episodes in the moving success / collision / return statistics of the log."""
    torch_threads: int = 1
    """torch.set_num_threads for the run (2-core machine: leave a core to the rest)."""
    update_threads: int = 1
    """Python threads per update (1 or 2; 2 needs a second idle core).
    With 2, the parts of an update that are independent run side by side: the two critics'
    target values and steps whenever both train (Stage 2, single-stage methods with
    ``train_safety_critic``), the actor's samples for the targets and for its own step in
    those phases, and Stage 2's two actor gradients g1 and g2 (concurrent backward passes
    over the shared actor graph). Every tensor is computed by the same
    operations on the same inputs as with 1, so the run's log and weights are the same bit
    for bit (tested); only the wall time changes."""
    single_critic_threads: int | None = None
    """torch threads of the updates in a phase that trains one critic (None: torch_threads).
    Stage 1, ``safety_only`` and single-stage methods without ``train_safety_critic`` have
    no independent halves for ``update_threads`` to overlap; 2 runs their matrix products
    on both cores instead (``studies.bench_trainer --set single_critic_threads=2`` times
    it). Only for a training alone on the machine: beside another process, two OpenMP
    teams on two cores stall each other. The
    kernels give the same bits as on one thread at the shipped recipes' sizes (tested; on
    another CPU a kernel could split a reduction by thread count, so check there), so
    the run's log and weights do not change, only its wall time."""
    checkpoint_every: int = 0
    """Environment steps between intermediate checkpoints (with replay data, for resuming)."""
    save_replay: bool = False
    """Also write the replay data (replay.npz) beside the final checkpoint."""
    policy_snapshot_every: int = 0
    """Environment steps between snapshots of the deployable policy
    (``snapshots/policy_<env steps>.npz``, a few hundred KB each; 0: none). They let a
    study evaluate the policy along training, e.g. how much the final one depends on the
    update it was taken at."""
    actor_ema: float = 0.0
    """Polyak rate of an exponential moving average of the actor's parameters, updated
    after every actor step (``ema <- ema + actor_ema * (actor - ema)``; 0: none). Two-stage
    methods start it from the Stage-1 actor at the first Stage-2 actor step, so it
    averages Stage-2 policies only. The average is deployment-only: nothing in training
    reads it, so the run's log and ``policy.npz`` are those of the same run without it.
    It is written as ``policy_ema.npz`` (and ``snapshots/ema_<env steps>.npz`` beside the
    policy snapshots)."""

    def __post_init__(self) -> None:
        def fail(name: str, what: str) -> None:
            raise ValueError(f"TrainConfig.{name} {what}; got {getattr(self, name)!r}")

        if not isinstance(self.env_id, str) or not self.env_id:
            fail("env_id", "must be a non-empty gymnasium id")
        if not isinstance(self.env_kwargs, dict):
            fail("env_kwargs", "must be a dict of environment options")
        # Plain data only (a nested option such as the sensor as a dict, which the env
        # accepts too), so that the config, the checkpoint (loaded with weights_only=True)
        # and policy.npz's JSON metadata can all hold it.
        object.__setattr__(self, "env_kwargs", _plain(self.env_kwargs))
        if self.eval_env_kwargs is not None:
            if not isinstance(self.eval_env_kwargs, dict):
                fail("eval_env_kwargs", "must be None or a dict of environment options")
            object.__setattr__(self, "eval_env_kwargs", _plain(self.eval_env_kwargs))
        if self.method not in METHODS:
            fail("method", f"must be one of {METHODS}")
        for name in (
            "seed",
            "steps",
            "num_envs",
            "batch_size",
            "buffer_size",
            "learning_starts",
            "stage2_critic_warmup",
            "log_window",
            "torch_threads",
            "update_threads",
            "checkpoint_every",
            "policy_snapshot_every",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                fail(name, "must be an integer")
        for name in (
            "steps",
            "num_envs",
            "batch_size",
            "buffer_size",
            "log_window",
            "torch_threads",
        ):
            if getattr(self, name) < 1:
                fail(name, "must be >= 1")
        for name in ("seed", "learning_starts", "stage2_critic_warmup", "checkpoint_every",
                     "policy_snapshot_every"):
            if getattr(self, name) < 0:
                fail(name, "must be >= 0")
        sct = self.single_critic_threads
        if sct is not None and (isinstance(sct, bool) or not isinstance(sct, int) or sct < 1):
            fail("single_critic_threads", "must be None or an integer >= 1")
        if self.update_threads not in (1, 2):
            fail("update_threads", "must be 1 or 2 (one update has two independent halves)")
        if not 0.0 < self.stage1_fraction < 1.0:
            fail("stage1_fraction", "must lie in (0, 1)")
        if not (math.isfinite(self.updates_per_step) and self.updates_per_step > 0):
            fail("updates_per_step", "must be a positive number")
        if not 0.0 < self.gamma < 1.0:
            fail("gamma", "must lie in (0, 1) (the certificate is (1 - gamma) V1)")
        if not 0.0 < self.tau <= 1.0:
            fail("tau", "must lie in (0, 1]")
        for name in ("actor_hidden", "critic_hidden"):
            v = getattr(self, name)
            if not (
                isinstance(v, tuple)
                and v
                and all(isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in v)
            ):
                fail(name, "must be a non-empty tuple of positive integers")
        if isinstance(self.action_low, list):  # a TOML array or JSON list
            object.__setattr__(self, "action_low", tuple(self.action_low))
        if self.action_low is not None and not (
                isinstance(self.action_low, tuple) and self.action_low
                and all(isinstance(x, int | float) and not isinstance(x, bool)
                        and -1.0 <= x < 1.0 for x in self.action_low)):
            fail("action_low", "must be None or a non-empty tuple of floors in [-1, 1), one "
                 "per action dimension (normalised actions; -1 leaves a dimension free)")
        if self.action_low is not None:
            object.__setattr__(self, "action_low", tuple(float(x) for x in self.action_low))
        for name in ("actor_lr", "critic_lr", "alpha_lr", "stage2_lr", "init_alpha", "rmsprop_eps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                fail(name, "must be a positive number")
        if self.target_entropy is not None and not math.isfinite(self.target_entropy):
            fail("target_entropy", "must be None or a finite number")
        if self.v1_target_action not in ("sample", "mean"):
            fail("v1_target_action", "must be 'sample' or 'mean'")
        if self.task_reward not in ("clf", "dense"):
            fail("task_reward", "must be 'clf' (Eq. 2) or 'dense'")
        if not 0.0 <= self.mix_weight <= 1.0:
            fail("mix_weight", "must lie in [0, 1]")
        if self.cert_tolerance is not None and not (
                0.0 <= self.cert_tolerance < 1.0 and self.method == "cac"):
            fail("cert_tolerance", "must be None or in [0, 1), and applies to method 'cac' "
                 "(the certificate lies in (0, 1])")
        if self.collision_guard is not None and not (
                isinstance(self.collision_guard, int | float)
                and not isinstance(self.collision_guard, bool)
                and 0.0 <= self.collision_guard < 1.0 and self.method == "cac"):
            fail("collision_guard", "must be None or a collision-rate margin in [0, 1), and "
                 "applies to method 'cac'")
        if self.cert_tail is not None and not (
                isinstance(self.cert_tail, int | float) and not isinstance(self.cert_tail, bool)
                and 0.0 < self.cert_tail < 1.0 and self.cert_tolerance is not None):
            fail("cert_tail", "must be None or a fraction in (0, 1), and needs cert_tolerance "
                 "(it changes the statistic the certificate guard watches)")
        if self.recovery_step not in ("j1", "j1_entropy", "stage1"):
            fail("recovery_step", "must be 'j1' (ascend J1 alone), 'j1_entropy' (ascend "
                 "J1 + alpha H, the same step) or 'stage1' (Stage 1's update)")
        if self.recovery_step != "j1" and self.cert_tolerance is None \
                and self.collision_guard is None:
            fail("recovery_step", "only acts with a guard: set cert_tolerance or "
                 "collision_guard")
        if self.cert_recent is not None and not (
                isinstance(self.cert_recent, int) and not isinstance(self.cert_recent, bool)
                and self.cert_recent >= 1 and self.method in TWO_STAGE):
            fail("cert_recent", "must be None or a positive number of transitions, and "
                 f"applies to the two-stage methods {TWO_STAGE}")
        if isinstance(self.cert_ema_updates, bool) or not (
                isinstance(self.cert_ema_updates, int) and self.cert_ema_updates >= 1):
            fail("cert_ema_updates", "must be an integer >= 1")
        if not 0.0 <= self.delta < 1.0:
            fail("delta", "must lie in [0, 1) (cos(step, g1) >= delta; negative never acts)")
        if self.stage2_lr_final is not None and not (
                isinstance(self.stage2_lr_final, int | float)
                and not isinstance(self.stage2_lr_final, bool)
                and 0.0 <= self.stage2_lr_final <= self.stage2_lr and self.two_stage):
            fail("stage2_lr_final", "must be None or in [0, stage2_lr], and applies to the "
                 f"two-stage methods {TWO_STAGE} (the others have no Stage 2)")
        if self.stage2_anneal_gate is not None and not (
                isinstance(self.stage2_anneal_gate, int | float)
                and not isinstance(self.stage2_anneal_gate, bool)
                and 0.0 < self.stage2_anneal_gate <= 1.0 and self.stage2_lr_final is not None):
            fail("stage2_anneal_gate", "must be None or a success rate in (0, 1], and needs "
                 "stage2_lr_final (it says when that anneal starts)")
        if self.stage1_gate is not None and not (
                isinstance(self.stage1_gate, int | float)
                and not isinstance(self.stage1_gate, bool)
                and 0.0 < self.stage1_gate <= 1.0 and self.two_stage):
            fail("stage1_gate", "must be None or a success rate in (0, 1], and applies to "
                 f"the two-stage methods {TWO_STAGE} (the others have no Stage 1 to end)")
        for name in ("stage1_gate_window", "stage1_gate_max_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                fail(name, "must be a non-negative integer (env steps)")
        if self.stage1_gate is not None and not (
                self.stage1_gate_window > 0 and self.stage1_gate_max_steps > 0):
            fail("stage1_gate", "needs stage1_gate_window > 0 and stage1_gate_max_steps > 0 "
                 "(how long to measure, and how far Stage 1 may run on)")
        if self.stage1_gate is None and self.stage1_gate_max_steps:
            fail("stage1_gate_max_steps", "applies with stage1_gate (without it Stage 1 "
                 "ends on the clock)")
        s2 = dict(self.stage_steps()).get("stage2", 0)  # 0 for the single-stage methods
        if isinstance(self.stage2_anneal_min_steps, bool) or not (
                isinstance(self.stage2_anneal_min_steps, int)
                and 0 <= self.stage2_anneal_min_steps <= s2):
            fail("stage2_anneal_min_steps", f"must be an integer in [0, {s2}] (Stage 2's "
                 "env steps)")
        if self.stage2_anneal_min_steps and self.stage2_anneal_gate is None:
            fail("stage2_anneal_min_steps", "applies with stage2_anneal_gate (without it the "
                 "anneal spans all of Stage 2)")
        if isinstance(self.stage2_lr_warmup, bool) or not (
                isinstance(self.stage2_lr_warmup, int) and 0 <= self.stage2_lr_warmup <= s2):
            fail("stage2_lr_warmup", f"must be an integer in [0, {s2}] (Stage 2's env steps;"
                 " the single-stage methods have none)")
        if isinstance(self.stage2_demos, bool) or not (
                isinstance(self.stage2_demos, int) and self.stage2_demos >= 0):
            fail("stage2_demos", "must be a non-negative integer (episodes of the filter)")
        if self.stage2_demos and not s2:
            fail("stage2_demos", f"applies to the two-stage methods {TWO_STAGE} only (the "
                 "demos are added where Stage 2 starts)")
        if self.stage2_step not in ("rmsprop", "sgd"):
            fail("stage2_step", "must be 'rmsprop' or 'sgd' (Adam would break e . g1 >= 0)")
        if not 0.0 <= self.rmsprop_decay < 1.0:
            fail("rmsprop_decay", "must lie in [0, 1)")
        if not (isinstance(self.actor_ema, int | float) and not isinstance(self.actor_ema, bool)
                and 0.0 <= self.actor_ema <= 1.0):
            fail("actor_ema", "must be a Polyak rate in [0, 1] (0: no averaged actor)")

    # -- derived quantities ----------------------------------------------------------------
    @property
    def two_stage(self) -> bool:
        return self.method in TWO_STAGE

    def stage_steps(self) -> list[tuple[str, int]]:
        """The run's phases as ``(phase, env steps)``; phases: stage1, stage2, single."""
        if self.method == "safety_only":
            return [("stage1", self.steps)]
        if self.method in ("goal_only", "balanced"):
            return [("single", self.steps)]
        s1 = round(self.steps * self.stage1_fraction)
        return [("stage1", s1), ("stage2", self.steps - s1)]

    def stage2_start(self) -> int | None:
        """Env steps at which Stage 2 starts, or None when the method has no Stage 2: as
        planned; a run with ``stage1_gate`` may start it later (its ``summary.json``, read by
        :func:`learners.averaging.run_stages`)."""
        phases = self.stage_steps()
        return phases[0][1] if phases[-1][0] == "stage2" else None

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["actor_hidden"] = list(self.actor_hidden)
        d["critic_hidden"] = list(self.critic_hidden)
        if self.action_low is not None:
            d["action_low"] = list(self.action_low)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s) {unknown}")
        d = dict(d)
        for name in ("actor_hidden", "critic_hidden", "action_low"):
            if d.get(name) is not None:
                d[name] = tuple(d[name])
        return cls(**d)
