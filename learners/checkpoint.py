"""Checkpoints: ``checkpoint.pt`` (everything, torch) and ``policy.npz`` (numpy-only policy).

``checkpoint.pt`` holds the actor, both critics and their targets, every optimiser, the
entropy temperature, the Stage-2 preconditioner state, the RNG states, the resolved
config, the environment id and options, the observation and action spaces and the
package versions. It loads with ``torch.load(weights_only=True)``. :func:`load_critic`
turns it into a :class:`SafetyCritic` for the calibration study.

``policy.npz`` is the deployment file: the Linear layers of the actor's deterministic path
``obs -> relu(W x + b) ... -> tanh(W x + b)`` as ``layer{i}_weight`` (out, in) and
``layer{i}_bias`` (float32), and ``metadata``, a JSON string (env id and options, spaces,
method, seed, config, versions, the producing command). ``controllers.policy`` runs it with
numpy alone.
"""

from __future__ import annotations

import json
import platform
import sys
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from learners.config import TrainConfig
from learners.networks import Actor, TwinQ
from safenav.spaces import check_spaces, space_dict

if TYPE_CHECKING:
    from learners.trainer import Trainer

__all__ = [
    "CHECKPOINT_FORMAT",
    "POLICY_FORMAT",
    "SafetyCritic",
    "certificate",
    "check_env_spaces",
    "export_policy",
    "host_info",
    "load_checkpoint",
    "load_critic",
    "load_replay",
    "package_versions",
    "pretrained",
    "save_checkpoint",
    "shipped",
    "slim_checkpoint",
    "space_dict",
]

CHECKPOINT_FORMAT = "safenav.learners.checkpoint/1"
POLICY_FORMAT = "safenav.learners.policy/1"


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("safenav", "torch", "numpy", "gymnasium", "cvxpy", "clarabel", "scipy"):
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def host_info() -> dict[str, str]:
    """The machine a run was trained on, as far as it decides the arithmetic: the CPU model,
    its architecture and the vector instruction set torch's CPU kernels dispatch to.

    A seeded run repeats bit for bit on one host with the same package versions (the
    training tests check it). On another CPU the kernels can differ (AVX2 against AVX-512,
    say), the logs part in the last digits within the first updates, and the training is
    a new draw of the recipe rather than a copy of the run."""
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        capability = str(torch.backends.cpu.get_cpu_capability())
    except (AttributeError, RuntimeError):  # torch builds without the query
        capability = "unknown"
    return {"cpu": cpu, "machine": platform.machine() or "unknown",
            "torch_cpu_capability": capability}


def _env_id(trainer: Trainer) -> str:
    return trainer.cfg.env_id


def save_checkpoint(trainer: Trainer, path: str | Path, replay: bool = False) -> Path:
    """Write everything needed to resume ``trainer`` or to evaluate its critics.

    ``replay=True`` also writes the replay data to ``replay.npz`` beside it (needed by
    :meth:`Trainer.resume`; ~40 MB per 200k transitions on Nav2D).
    """
    path = Path(path)
    t = trainer
    bitgen = t.rng.bit_generator.state
    state = {
        "format": CHECKPOINT_FORMAT,
        "config": t.cfg.to_dict(),
        "env_id": _env_id(t),
        "env_kwargs": dict(t.cfg.env_kwargs),
        "observation_space": space_dict(t.env.single_observation_space),
        "action_space": space_dict(t.env.single_action_space),
        "alpha0": t.alpha0,
        "beta0": t.beta0,
        "actor": t.actor.state_dict(),
        "actor_ema": None if t.actor_ema is None else t.actor_ema.state_dict(),
        "q1": t.q1.state_dict(),
        "q1_targ": t.q1_targ.state_dict(),
        "q2": None if t.q2 is None else t.q2.state_dict(),
        "q2_targ": None if t.q2_targ is None else t.q2_targ.state_dict(),
        "actor_opt": t.actor_opt.state_dict(),
        "q1_opt": t.q1_opt.state_dict(),
        "q2_opt": None if t.q2_opt is None else t.q2_opt.state_dict(),
        "alpha_opt": t.alpha_opt.state_dict(),
        "log_alpha": t.log_alpha.detach().clone(),
        "rms_v": torch.from_numpy(t.rms_v.copy()),
        "rms_t": t.rms_t,
        "cert_ema": t.cert_ema,
        "cert_ref": t.cert_ref,
        "collision_ref": t.collision_ref,
        "anneal_start": t.anneal_start,
        "stage1_extra": t.stage1_extra,
        "stage1_end_rate": t.stage1_end_rate,
        "demo_stats": dict(t.demo_stats),
        "gate_episodes": [[int(a), int(b)] for a, b in t._gate_episodes],
        "env_step": t.env_step,
        "updates": t.updates,
        "phase_index": t.phase_index,
        "n_episodes": t.n_episodes,
        "stage2_warm": t.stage2_warm,
        "replay_pos": t.buffer.pos,
        "replay_size": t.buffer.size,
        "credit": t._credit,
        "recent_episodes": [[float(x) for x in e] for e in t._episodes],
        "torch_generator": t.gen.get_state(),
        "numpy_generator": json.dumps(bitgen),
        "cert_generators": None if t.cert_gen is None else [
            t.cert_gen.get_state(), json.dumps(t.cert_rng.bit_generator.state)],
        "versions": package_versions(),
        "host": host_info(),
        "command": t.command,
    }
    if replay:
        rtmp = path.with_name("replay.tmp.npz")
        np.savez(rtmp, **{k: np.asarray(v) for k, v in t.buffer.state_dict().items()})
        rtmp.replace(path.with_name("replay.npz"))
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    tmp.replace(path)
    return path


def load_replay(buffer, path: str | Path) -> None:
    """Fill ``buffer`` from a ``replay.npz`` written by :func:`save_checkpoint`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"no replay data at {path}; resuming needs the replay.npz "
            "that intermediate checkpoints write"
        )
    with np.load(path, allow_pickle=False) as d:
        buffer.load_state_dict({k: d[k] for k in d.files})


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """The raw checkpoint dictionary (``weights_only`` loading: no code is unpickled)."""
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoint.pt"
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint")
    return state


def export_policy(trainer: Trainer, path: str | Path, command: str | None = None,
                  actor: Actor | None = None) -> Path:
    """Write the numpy deployment file ``policy.npz`` (module docstring) of the trainer's
    actor, or of ``actor`` (its averaged actor, ``TrainConfig.actor_ema``)."""
    path = Path(path)
    t = trainer
    layers = (t.actor if actor is None else actor).deterministic_layers()
    arrays: dict[str, np.ndarray] = {}
    for i, lin in enumerate(layers):
        arrays[f"layer{i}_weight"] = lin.weight.detach().numpy().astype(np.float32)
        arrays[f"layer{i}_bias"] = lin.bias.detach().numpy().astype(np.float32)
    meta = {
        "format": POLICY_FORMAT,
        "env_id": _env_id(t),
        "env_kwargs": dict(t.cfg.env_kwargs),
        "observation_space": space_dict(t.env.single_observation_space),
        "action_space": space_dict(t.env.single_action_space),
        "method": t.cfg.method,
        "seed": t.cfg.seed,
        "config": t.cfg.to_dict(),
        "versions": package_versions(),
        "host": host_info(),
        "command": command if command is not None else " ".join(sys.argv),
        "n_layers": len(layers),
        "activation": Actor.activation,
        "output": "tanh",
        "env_steps": t.env_step,
    }
    if actor is not None:
        meta["actor_ema"] = float(t.cfg.actor_ema)
    if t.cfg.action_low is not None:
        meta["action_low"] = [float(x) for x in t.cfg.action_low]
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, metadata=np.array(json.dumps(meta)), **arrays)
    tmp.replace(path)
    return path


class SafetyCritic:
    """The trained safety critic of a checkpoint and the actor it certifies.

    ``certificate(obs) = (1 - gamma) V1(obs)``, with ``V1(s) = min_k Q1_k(s, a)`` at the
    action the critic was trained for (``v1_target_action``): the mean of ``min_k Q1_k``
    over ``n_samples`` draws ``a ~ pi(s)`` ("sample", from a fixed-seed generator, so the
    estimate is deterministic), or ``a = tanh(mean(s))`` ("mean"). Values are returned as
    estimated, not clipped to (0, 1]: a calibration study should see the critic's errors.
    """

    def __init__(self, state: dict[str, Any]) -> None:
        self.config = TrainConfig.from_dict(state["config"])
        obs_dim = state["observation_space"]["shape"][0]
        act_dim = state["action_space"]["shape"][0]
        gen = torch.Generator().manual_seed(0)
        self.actor = Actor(obs_dim, act_dim, self.config.actor_hidden, gen)
        self.actor.load_state_dict(state["actor"])
        self.q1 = TwinQ(obs_dim, act_dim, self.config.critic_hidden, gen)
        self.q1.load_state_dict(state["q1"])
        self.actor.eval()
        self.q1.eval()
        self.gamma = self.config.gamma
        self.observation_space = state["observation_space"]
        self.env_id = state["env_id"]

    def value(self, obs, action: str | None = None, n_samples: int = 32) -> np.ndarray:
        """``V1(obs)`` for a batch ``(B, obs_dim)`` (or one observation)."""
        mode = action or self.config.v1_target_action
        if mode not in ("sample", "mean"):
            raise ValueError(f"action must be 'sample' or 'mean', got {mode!r}")
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        single = o.ndim == 1
        o = o.reshape(-1, self.observation_space["shape"][0])
        with torch.no_grad():
            if mode == "mean":
                v = self.q1(o, self.actor.act_mean(o)).min(0).values
            else:
                gen = torch.Generator().manual_seed(0)
                rep = o.repeat_interleave(n_samples, 0)
                noise = torch.randn(
                    len(rep), self.actor.mean.out_features, generator=gen, dtype=torch.float64
                )
                a, _ = self.actor.sample(rep, noise)
                v = self.q1(rep, a).min(0).values.reshape(-1, n_samples).mean(1)
        v = v.numpy().astype(np.float64)
        return v[0] if single else v

    def certificate(self, obs, action: str | None = None, n_samples: int = 32) -> np.ndarray:
        """``c(obs) = (1 - gamma) V1(obs)``, nominally in (0, 1]."""
        return (1.0 - self.gamma) * self.value(obs, action, n_samples)


def check_env_spaces(state: dict[str, Any], env) -> None:
    """Raise ``ValueError`` naming the first difference between the checkpoint's spaces and
    ``env``'s (single-environment ``observation_space`` / ``action_space``)."""
    check_spaces(state, env)


def load_critic(path: str | Path, env=None) -> SafetyCritic:
    """The :class:`SafetyCritic` of a ``checkpoint.pt`` (or of a run directory); with
    ``env``, first check that its spaces are the checkpoint's (``ValueError`` otherwise)."""
    state = load_checkpoint(path)
    if env is not None:
        check_env_spaces(state, env)
    return SafetyCritic(state)


def certificate(source: str | Path | SafetyCritic, obs, **kwargs) -> np.ndarray:
    """``c(obs) = (1 - gamma) V1(obs)`` from a checkpoint path or a :class:`SafetyCritic`."""
    critic = source if isinstance(source, SafetyCritic) else load_critic(source)
    return critic.certificate(obs, **kwargs)


PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"
"""Shipped run directories: ``pretrained/<env id with '/' as '__'>/<method>/`` for each
environment's default recipe, ``pretrained/<env>/<recipe>/<method>/`` for a named one
(``learners.reproduce.NAMED_RECIPES``)."""


def _slug(env_id: str) -> str:
    return env_id.replace("/", "__")


def shipped() -> list[tuple[str, str]]:
    """``(env_id, method)`` of every shipped policy of the default recipes."""
    out = []
    for policy in sorted(PRETRAINED_DIR.glob("*/*/policy.npz")):
        out.append((policy.parent.parent.name.replace("__", "/"), policy.parent.name))
    return out


def shipped_recipes() -> list[tuple[str, str, str]]:
    """``(env_id, recipe, method)`` of every shipped policy of a named recipe."""
    return sorted((p.parent.parent.parent.name.replace("__", "/"), p.parent.parent.name,
                   p.parent.name) for p in PRETRAINED_DIR.glob("*/*/*/policy.npz"))


def pretrained_dir(env_id: str, method: str, recipe: str | None = None) -> Path:
    """Where the shipped ``env_id``/``method`` run of ``recipe`` (None: the default) lives,
    whether or not it exists."""
    base = PRETRAINED_DIR / _slug(env_id)
    return base / method if recipe is None else base / recipe / method


def pretrained(env_id: str, method: str, recipe: str | None = None) -> Path:
    """The shipped run directory (``policy.npz``, ``checkpoint.pt``) for ``env_id``/``method``:
    of the environment's default recipe, or of the named ``recipe`` (see the README's
    Learners section; e.g. ``"paper"`` on AUV2D). Some policies need environment options
    (AUV2D's default ones observe the velocity over ground, ``velocity_obs = "both"``):
    :func:`make_env` makes the environment a policy was made for.

    Loadable with ``controllers.make("policy", env, checkpoint=path)`` and, for the
    certificate, :func:`load_critic`.

    Raises:
        FileNotFoundError: naming what is shipped and the command that trains the missing one.
    """
    from learners.config import METHODS

    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {METHODS}")
    if recipe is not None and (not isinstance(recipe, str) or not recipe.isidentifier()
                               or recipe in METHODS):
        raise ValueError(f"recipe must be None (the default) or a recipe name, got {recipe!r}")
    d = pretrained_dir(env_id, method, recipe)
    if not (d / "policy.npz").is_file():
        have = ", ".join([f"{e}:{m}" for e, m in shipped()]
                         + [f"{e}:{r}:{m}" for e, r, m in shipped_recipes()]) or "none"
        flag = "" if recipe is None else f" --recipe {recipe}"
        what = f"pretrained {method} policy for {env_id}" + (
            "" if recipe is None else f" of recipe {recipe!r}")
        raise FileNotFoundError(
            f"no {what} (looked in {d}); shipped: {have}. Train it with "
            f"`python -m learners.reproduce --env {env_id}{flag} --methods {method}`"
        )
    return d


def make_env(checkpoint: str | Path, **options: Any):
    """The environment a saved policy was made for: ``gymnasium.make(env_id, **deployment
    options, **options)``, its id and options read from the policy's metadata (a run
    directory or a ``policy.npz``). The deployment options are those it is evaluated with
    (:func:`safenav.spaces.deployment_options`: training-only options such as exploring
    starts are left out); ``options`` add to or override them."""
    import gymnasium as gym

    import safenav  # noqa: F401  (registers the environments)
    from controllers.policy import load_policy
    from safenav.spaces import deployment_options

    _, meta = load_policy(checkpoint)
    return gym.make(meta["env_id"], **{**(deployment_options(meta) or {}), **options})


_SLIM_KEYS = ("format", "config", "env_id", "env_kwargs", "observation_space", "action_space",
              "alpha0", "beta0", "actor", "q1", "versions", "host", "command", "env_step",
              "updates")


def slim_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """Write the part of a ``checkpoint.pt`` that evaluation needs (the actor and the safety
    critic Q1, float32) — what is shipped as pretrained weights. It loads with
    :func:`load_critic` like the full checkpoint but cannot resume training."""
    state = load_checkpoint(src)
    slim = {k: state[k] for k in _SLIM_KEYS if k in state}
    for net in ("actor", "q1"):
        slim[net] = {k: v.to(torch.float32) if v.is_floating_point() else v
                     for k, v in state[net].items()}
    slim["slim"] = True
    dst = Path(dst)
    torch.save(slim, dst)
    return dst
