"""Method names of a study -> controllers: the one place where that mapping lives.

=====================  ===================================================================
``nominal``, ``cbf_qp``,  model-based: ``controllers.make(name, env, **options)``
``mpc_cbf``
``cac``, ``safety_only``, learned: ``controllers.make("policy", env, checkpoint=path,
``goal_only``,            **options)``; the checkpoint comes from the study file's
``balanced``,             ``[checkpoints.<method>]`` table, else from
``unrestricted``          ``learners.pretrained(env_id, method)``
``<learned>+shield``      the learned policy inside ``controllers.make("shielded", env,
                          inner=policy, **options)`` (a CBF-QP filter over it)
``<learned>+cert``        the learned policy filtered by its own safety critic,
                          ``learners.deploy.CertificateFilter(env, checkpoint, **options)``
                          (options ``threshold``, ``samples``; needs ``checkpoint.pt``)
=====================  ===================================================================

A variant's ``model_scale`` gives the model-based part of a controller a mismatched model
(``model=env.unwrapped.model.with_params(...)``, rebuilt when the episode's model changes,
e.g. the AUV's per-episode current); ``"damping"`` scales every damping coefficient.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["LEARNED", "MODEL_BASED", "Unavailable", "build", "check_buildable", "is_known",
           "is_learned", "known_methods", "resolve", "scaled_model"]

MODEL_BASED = ("nominal", "cbf_qp", "mpc_cbf")
LEARNED = ("cac", "safety_only", "goal_only", "balanced", "unrestricted")
SHIELD_SUFFIX = "+shield"
CERT_SUFFIX = "+cert"


class Unavailable(RuntimeError):
    """A method that cannot be built here yet (module not written, no checkpoint).

    ``missing_checkpoint`` is ``(env_id, method)`` when the only thing missing is a learned
    method's checkpoint.
    """

    def __init__(self, message: str, missing_checkpoint: tuple[str, str] | None = None):
        super().__init__(message)
        self.missing_checkpoint = missing_checkpoint


def known_methods() -> list[str]:
    return [*MODEL_BASED, *LEARNED, *(m + SHIELD_SUFFIX for m in LEARNED),
            *(m + CERT_SUFFIX for m in LEARNED)]


def is_known(method: str) -> bool:
    return method in known_methods()


def is_learned(method: str) -> bool:
    return method in LEARNED


def learned_part(method: str) -> str | None:
    """The learned policy a method runs (``cac`` for ``cac+shield``), or None."""
    base = method.removesuffix(SHIELD_SUFFIX).removesuffix(CERT_SUFFIX)
    return base if base in LEARNED else None


def _controller_module(name: str) -> str:
    import controllers

    return controllers.REGISTRY[name].split(":")[0]


def _require_controller(name: str) -> None:
    mod = _controller_module(name)
    if importlib.util.find_spec(mod) is None:
        raise Unavailable(f"controller {name!r} is not available: module {mod} does not exist "
                          f"yet")


# The files of a run directory that evaluation reads: the deployed policy and the
# checkpoint the safety critic comes from (studies.calibration). Logs, snapshots and what
# learners.averaging or studies.select write next to them do not change a run's rows.
_EVALUATED_FILES = ("policy.npz", "checkpoint.pt")


def _sha256(path: Path) -> str:
    """Fingerprint of a checkpoint: the file, or a run directory's evaluated files."""
    h = hashlib.sha256()
    if path.is_dir():
        files = [path / name for name in _EVALUATED_FILES if (path / name).is_file()]
    else:
        files = [path]
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _checkpoint(method: str, env_id: str, seed: int, table: dict[str, Any],
                pretrained: bool = True, variant: str = "default",
                optional: bool = False, recipe: str | None = None) -> Path:
    from studies.spec import StudyError

    if method in table and env_id in table[method]:
        entry = table[method][env_id]
        if isinstance(entry, dict):
            if str(seed) not in entry:
                raise StudyError(f"[checkpoints.{method}] {env_id!r} has no entry for seed "
                                 f"{seed}; it has {sorted(entry)}")
            entry = entry[str(seed)]
        path = Path(entry).expanduser()
        unfinished = path.is_dir() and not (path / "policy.npz").exists()
        if not path.exists() or unfinished:
            msg = (f"missing checkpoint for {method} on {env_id}: {str(path)!r} "
                   + ("holds no policy.npz yet (a training still running, or one that "
                      "stopped early)" if unfinished else "does not exist"))
            if optional:  # produced by another study that has not run yet
                raise Unavailable(f"{msg} (variant {variant!r} is optional: run the study "
                                  f"that trains it first)")
            raise StudyError(msg)
        return path.resolve()
    if not pretrained:
        raise Unavailable(f"no checkpoint for {method} on {env_id} in variant {variant!r}: the "
                          f"variant trains its own policy (a 'train' table or retrain = true), "
                          f"so the shipped learners.pretrained policy does not apply; name one "
                          f"in the variant's checkpoints table or run with --train-missing",
                          (env_id, method))
    try:
        learners = importlib.import_module("learners")
    except ImportError as e:  # pragma: no cover - learners is part of the project
        raise Unavailable(f"no checkpoint for {method} on {env_id}: cannot import learners "
                          f"({e})", (env_id, method)) from None
    pretrained = getattr(learners, "pretrained", None)
    if pretrained is None:
        raise Unavailable(f"no checkpoint for {method} on {env_id}: none in the study file and "
                          f"learners.pretrained does not exist yet", (env_id, method))
    try:
        return Path(pretrained(env_id, method, recipe=recipe)).resolve()
    except Exception as e:
        raise Unavailable(f"no checkpoint for {method} on {env_id}: learners.pretrained "
                          f"says: {e}", (env_id, method)) from None


def resolve(spec, checkpoints: dict[str, Any], pretrained: bool = True,
            optional: bool = False, recipe: str | None = None):
    """``spec`` with its checkpoint resolved (learned methods); raises :class:`Unavailable`.

    ``pretrained=False``: only ``checkpoints`` may supply it (a variant that trains its own).
    ``optional=True``: a named checkpoint that does not exist is :class:`Unavailable`
    (skippable) rather than an error in the study file.
    """
    base = learned_part(spec.method)
    if base is None:
        _require_controller(spec.method)
        return spec
    _require_controller("policy")
    if spec.method.endswith(SHIELD_SUFFIX):
        _require_controller("shielded")
    path = _checkpoint(base, spec.env_id, spec.seed, checkpoints, pretrained, spec.variant,
                       optional, recipe)
    if spec.method.endswith(CERT_SUFFIX) and not (
            (path / "checkpoint.pt").is_file() if path.is_dir() else path.suffix == ".pt"):
        from studies.spec import StudyError

        raise StudyError(f"{spec.method} on {spec.env_id} (variant {spec.variant!r}) needs the "
                         f"safety critic of a training checkpoint, and {str(path)!r} has none: "
                         f"name a run directory holding checkpoint.pt, or a checkpoint.pt")
    return dataclasses.replace(spec, checkpoint=str(path), checkpoint_sha256=_sha256(path))


def scaled_model(model, scale: dict[str, float]):
    """``model.with_params`` with each named parameter multiplied by its factor."""
    if not scale:
        return model
    params = getattr(model, "params", None)
    if params is None:
        raise ValueError(f"model_scale needs a model with parameters; "
                         f"{type(model).__name__} has none")
    fields = {f.name for f in dataclasses.fields(params)}
    changes: dict[str, Any] = {}
    for name, factor in scale.items():
        targets = sorted(f for f in fields if "damping" in f) if name == "damping" else [name]
        for t in targets:
            if t not in fields:
                raise ValueError(f"model_scale: {type(params).__name__} has no parameter "
                                 f"{t!r}; known: {sorted(fields)} (or 'damping')")
            changes[t] = float(getattr(params, t)) * float(factor)
    return model.with_params(**changes)


class MismatchedModel:
    """A controller whose model is the episode's true model with scaled parameters.

    The inner controller is rebuilt (``factory(model=...)``) when the environment publishes
    a new model, i.e. at most once per episode; it is built from the episode's model so the
    mismatch is exactly ``model_scale`` and nothing else.
    """

    def __init__(self, env, factory, scale: dict[str, float]) -> None:
        self.env, self._factory, self._scale = env, factory, dict(scale)
        self._for = None
        self._inner = None

    def reset(self, seed: int | None = None) -> None:
        true = self.env.unwrapped.model
        if self._inner is None or true is not self._for:
            self._inner = self._factory(model=scaled_model(true, self._scale))
            self._for = true
        self._inner.reset(seed=seed)

    def act(self, obs, info):
        return self._inner.act(obs, info)

    @property
    def last_result(self):
        return getattr(self._inner, "last_result", None)


class Reseeded:
    """Runs ``inner`` with controller seed ``f(episode seed, repeat)`` (repeated rollouts)."""

    def __init__(self, inner, repeat: int) -> None:
        self.inner, self.repeat = inner, int(repeat)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None and self.repeat:
            seed = int(np.random.SeedSequence([int(seed), self.repeat]).generate_state(1)[0])
        self.inner.reset(seed=seed)

    def act(self, obs, info):
        return self.inner.act(obs, info)

    @property
    def last_result(self):
        return getattr(self.inner, "last_result", None)


def make_env(spec):
    import gymnasium as gym

    from studies.spec import coerce_env_options

    return gym.make(spec.env_id, **coerce_env_options(spec.env_id, spec.env_options))


def build(spec, env=None):
    """(env, controller) for a resolved :class:`~studies.spec.RunSpec`."""
    import controllers

    env = make_env(spec) if env is None else env
    opts = dict(spec.method_options)
    base = learned_part(spec.method)
    if base is None:
        def factory(**extra):
            return controllers.make(spec.method, env, **opts, **extra)
    else:
        if spec.method.endswith(CERT_SUFFIX):
            from learners.deploy import CertificateFilter

            if spec.model_scale:
                raise ValueError(f"model_scale does not apply to {spec.method!r} (a learned "
                                 f"policy and its critic have no model)")
            return env, CertificateFilter(env, spec.checkpoint, **opts)
        policy_opts = opts.pop("policy", {}) if spec.method.endswith(SHIELD_SUFFIX) else opts
        if policy_opts.pop("stochastic", False):
            from learners.deploy import StochasticPolicy

            policy = StochasticPolicy(env, spec.checkpoint, **policy_opts)
        else:
            policy = controllers.make("policy", env, checkpoint=spec.checkpoint, **policy_opts)
        if spec.method.endswith(SHIELD_SUFFIX):
            def factory(**extra):
                return controllers.make("shielded", env, inner=policy, **opts, **extra)
        else:
            if spec.model_scale:
                raise ValueError(f"model_scale does not apply to {spec.method!r} (a learned "
                                 f"policy has no model)")
            return env, policy
    if spec.model_scale:
        return env, MismatchedModel(env, factory, spec.model_scale)
    return env, factory()


def check_buildable(spec) -> None:
    """Build the run's controller and take one step, so bad options fail before the study."""
    from safenav import Controller

    env, ctrl = build(spec)
    if not isinstance(ctrl, Controller):
        raise TypeError(f"{spec.method!r} built a {type(ctrl).__name__}, which lacks "
                        f"reset(seed) / act(obs, info)")
    obs, info = env.reset(seed=0)
    ctrl.reset(seed=0)
    env.step(ctrl.act(obs, info))
    env.close()
