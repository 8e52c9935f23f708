"""Study files: a TOML grid of runs, parsed and resolved before any work starts.

A *run* is (environment, method, variant, seed); every run evaluates the same held-out
episode seeds ``eval_seed_base + i`` (``i < episodes``), so seed ``s`` is the same scene for
every method. Training (``learners``) seeds its environments with small integers, so the
default base of 1,000,000 keeps evaluation scenes out of every training stream.

Schema (every key is optional except ``study.envs`` and ``study.methods``)::

    [study]
    name = "compare"                 # results/<name>/ by default
    envs = ["safenav/Nav2D-v0", "safenav/AUV2D-v0"]
    methods = ["nominal", "cbf_qp", "cac", "cac+shield"]
    seeds = [0]                      # run seeds (the training seed of learned methods)
    episodes = 100                   # evaluation episodes per run
    eval_seed_base = 1_000_000
    repeats = 1                      # rollouts per episode seed (controller seed varies)
    record = 3                       # record trajectories of the first `record` episodes

    [env_options."safenav/AUV2D-v0"]  # fields of the env's config dataclass; a table
    sensor = { noise_std = 0.1 }      # replaces fields of a nested dataclass default

    [method_options.mpc_cbf]          # keyword arguments of controllers.make
    horizon = 10

    [checkpoints.cac]                 # learned methods; otherwise learners.pretrained
    "safenav/Nav2D-v0" = "runs/cac_nav/policy.npz"     # or { "0" = ..., "1" = ... } by seed

    [recipes]                         # which shipped recipe learners.pretrained supplies,
    "safenav/AUV2D-v0" = "paper"      #   per environment (default: the default recipe)

    [[variants]]                      # default: one variant named "default"
    name = "noise_0.1"
    env_options = { sensor = { noise_std = 0.1 } }
    method_options = { cbf_qp = { } }
    model_scale = { mass = 1.3 }      # controllers' model: parameter factors ("damping"
    envs = ["safenav/AUV2D-v0"]       #   scales every damping term); restrict the variant
    methods = ["cbf_qp", "mpc_cbf"]   #   to some envs / methods
    checkpoints = { balanced = { "safenav/Nav2D-v0" = "runs/w25" } }  # this variant's own
    recipes = { "safenav/AUV2D-v0" = "paper" }        # this variant's shipped recipe
    train = { mix_weight = 0.25 }     # TrainConfig overrides for studies that train them
                                      #   (train.env_options: env options of training only)
    retrain = true                    # the variant's env_options change training too
    optional = true                   # its named checkpoints come from another study: when
                                      #   one does not exist yet the run is skipped with a
                                      #   note (skip_unavailable), not a load error

    [train]                           # --train-missing: TrainConfig fields (steps, seed, ...)
    steps = 800_000
    method = { safety_only = { steps = 400_000 } }   # per-method overrides

    [profiles.full]                   # --profile full (compare --full): overrides of [study]
    episodes = 500

A variant with a ``train`` table or ``retrain = true`` needs a policy of its own for each
learned method: its ``checkpoints`` table, or one trained by ``--train-missing``; it never
falls back to ``learners.pretrained`` (whose policies were trained without the variant's
changes). Without either, a variant's ``env_options`` only change the evaluation (e.g. a
robustness study's sensor noise on the shipped policy).

Errors are :class:`StudyError`, raised while loading, naming the file and the problem.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import safenav

__all__ = ["HELD_OUT_SEED_BASE", "RunSpec", "Study", "StudyError", "coerce_env_options",
           "load_study", "parse_study"]

HELD_OUT_SEED_BASE = 1_000_000
"""Default first evaluation seed; seeds below it are for validation (tuning, selection)."""

_STUDY_KEYS = {"name", "description", "envs", "methods", "seeds", "episodes", "eval_seed_base",
               "repeats", "record"}
_TOP_KEYS = {"study", "env_options", "method_options", "checkpoints", "recipes", "variants",
             "profiles", "train"}
_VARIANT_KEYS = {"name", "env_options", "method_options", "model_scale", "envs", "methods",
                 "checkpoints", "recipes", "train", "retrain", "optional"}


class StudyError(ValueError):
    """A malformed or unresolvable study file; raised before any episode runs."""


@dataclass(frozen=True)
class RunSpec:
    """Everything one worker needs to rebuild a run's environment and controller.

    Plain data (picklable, JSON-able) so that it crosses process and Ray boundaries.
    """

    env_id: str
    method: str
    variant: str
    seed: int
    env_options: dict[str, Any] = field(default_factory=dict)
    method_options: dict[str, Any] = field(default_factory=dict)
    model_scale: dict[str, float] = field(default_factory=dict)
    checkpoint: str | None = None
    checkpoint_sha256: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def key(self) -> tuple[str, str, str, int]:
        return (self.env_id, self.method, self.variant, self.seed)

    @property
    def run_hash(self) -> str:
        """Fingerprint of everything that determines this run's rows (not its episode list)."""
        d = self.to_dict()
        d.pop("checkpoint")  # the file's content counts, not where it lies
        blob = json.dumps(d, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    @property
    def label(self) -> str:
        short = self.env_id.split("/")[-1]
        v = "" if self.variant == "default" else f" [{self.variant}]"
        return f"{short} {self.method}{v} s{self.seed}"


@dataclass(frozen=True)
class Study:
    """A parsed study: the grid, expanded into runs, and the shared evaluation seeds."""

    name: str
    runs: tuple[RunSpec, ...]
    episode_seeds: tuple[int, ...]
    repeats: int
    record: int
    envs: tuple[str, ...]
    methods: tuple[str, ...]
    variants: tuple[str, ...]
    source: str
    """The TOML text the study was parsed from."""
    path: str | None = None
    profile: str | None = None
    description: str = ""
    train: dict[str, Any] = field(default_factory=dict)
    """The [train] table: how to train missing learned policies (read by compare)."""
    skipped: tuple[tuple[str, str], ...] = ()
    """(run label, reason) of runs dropped with ``skip_unavailable``."""
    missing_checkpoints: tuple[tuple[str, str], ...] = ()
    """(env id, learned method) pairs dropped because no checkpoint was found."""
    variant_train: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Each variant's ``train`` table (TrainConfig overrides)."""
    missing_by_variant: tuple[tuple[str, str, str], ...] = ()
    """(variant, env id, learned method) triples dropped for want of a checkpoint."""

    @property
    def n_episodes(self) -> int:
        return len(self.runs) * len(self.episode_seeds) * self.repeats

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "description": self.description, "path": self.path,
            "profile": self.profile, "envs": list(self.envs), "methods": list(self.methods),
            "variants": list(self.variants), "repeats": self.repeats, "record": self.record,
            "episode_seeds": list(self.episode_seeds),
            "runs": [dict(r.to_dict(), run_hash=r.run_hash) for r in self.runs],
            "skipped": [list(s) for s in self.skipped], "train": self.train,
        }


def _fail(where: str, msg: str):
    raise StudyError(f"{where}: {msg}")


def _deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


_TRAIN_EXTRA = {"env_options", "progress"}


def _check_train_table(table: Any, where: str, per_method: bool = False) -> None:
    """A ``train`` table holds TrainConfig fields (plus ``env_options``, ``progress`` and,
    in ``[train]``, ``method`` tables of per-method overrides); fail before any training."""
    from learners.config import TrainConfig

    if not isinstance(table, dict):
        _fail(where, f"must be a table of TrainConfig fields, got {table!r}")
    known = {f.name for f in dataclasses.fields(TrainConfig)} | _TRAIN_EXTRA
    bad = sorted(set(table) - known - ({"method"} if per_method else set()))
    if bad:
        _fail(where, f"unknown TrainConfig field(s) {bad}")
    if not isinstance(table.get("env_options", {}), dict):
        _fail(where, f"env_options must be a table of environment options, "
                     f"got {table['env_options']!r}")
    if per_method:
        if not isinstance(table.get("method", {}), dict):
            _fail(where, f"method must be a table of per-method overrides, "
                         f"got {table['method']!r}")
        for m, sub in table.get("method", {}).items():
            _check_train_table(sub, f"{where}.method.{m}")


def coerce_env_options(env_id: str, options: dict[str, Any], where: str = "env_options"):
    """TOML values -> keyword arguments of ``gym.make(env_id, **kwargs)``.

    A table replaces fields of the field's dataclass default (``sensor = {noise_std = 0.1}``
    keeps the env's beams, field of view and range); arrays become tuples where the default
    is a tuple. Unknown option names raise :class:`StudyError` listing the known ones.
    """
    try:
        default = safenav.env_class(env_id).default_config
    except KeyError:
        _fail(where, f"unknown environment {env_id!r}; known: {list(safenav.ENV_IDS)}")
    return _coerce(default, options, f"{where} of {env_id}")


def _coerce(default_obj, options: dict[str, Any], where: str) -> dict[str, Any]:
    known = {f.name: getattr(default_obj, f.name) for f in dataclasses.fields(default_obj)}
    out = {}
    for k, v in options.items():
        if k not in known:
            _fail(where, f"unknown option {k!r} for {type(default_obj).__name__}; known: "
                         f"{sorted(known)}")
        d = known[k]
        if isinstance(v, dict):
            if not dataclasses.is_dataclass(d):
                _fail(where, f"option {k!r} takes a value, not a table")
            sub = _coerce(d, v, f"{where}.{k}")
            try:
                out[k] = dataclasses.replace(d, **sub)
            except (TypeError, ValueError) as e:
                _fail(where, f"option {k!r}: {e}")
        elif isinstance(v, list) and isinstance(d, tuple):
            out[k] = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        else:
            out[k] = v
    return out


def _as_list(value, where: str, kind=str) -> list:
    if isinstance(value, kind):
        return [value]
    if not isinstance(value, list) or not all(isinstance(x, kind) for x in value):
        _fail(where, f"must be a list of {kind.__name__}, got {value!r}")
    return list(value)


def _int(value, where: str, lo: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        _fail(where, f"must be an integer >= {lo}, got {value!r}")
    return value


def load_study(path: str | Path, **kwargs) -> Study:
    """Parse, resolve and validate the study file at ``path`` (keywords: :func:`parse_study`)."""
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"{path}: no such study file")
    return parse_study(path.read_text(), where=str(path), **kwargs)


def _check_recipes(table: Any, where: str, envs: set[str] | None = None) -> dict[str, str]:
    """A ``recipes`` table (env id -> the name of a shipped recipe), checked; ``envs``: the
    study's environments, which a top-level table must keep to."""
    if not isinstance(table, dict):
        _fail(where, "must be a table env_id -> recipe name")
    from learners.checkpoint import shipped_recipes

    shipped = shipped_recipes() if table else []
    for env_id, name in table.items():
        if env_id not in safenav.ENV_IDS:
            _fail(where, f"unknown environment {env_id!r}; known: {list(safenav.ENV_IDS)}")
        if envs is not None and env_id not in envs:
            _fail(where, f"a recipe for {env_id!r}, which is not in study.envs")
        if not isinstance(name, str) or not name.isidentifier():
            _fail(where, f"{env_id!r}: the recipe must be a name such as \"paper\", "
                         f"got {name!r}")
        have = sorted({r for e, r, _ in shipped if e == env_id})
        if name not in have:
            _fail(where, f"{env_id!r}: no shipped recipe {name!r}; shipped for it: "
                         f"{have or 'none but the default'} (learners/pretrained/)")
    return dict(table)


def parse_study(text: str, *, where: str = "<study>", profile: str | None = None,
                overrides: dict | None = None, skip_unavailable: bool = False,
                check_build: bool = True,
                extra_checkpoints: dict[str, dict[str, str]] | None = None,
                variant_checkpoints: dict[str, dict[str, dict[str, str]]] | None = None,
                only_variants: list[str] | tuple[str, ...] | None = None
                ) -> Study:
    """Parse a study from TOML text. ``overrides`` replace keys of ``[study]`` last.

    ``extra_checkpoints`` (method -> env id -> path) fill in checkpoints the file does not
    name, ahead of ``learners.pretrained``; ``variant_checkpoints`` (variant -> method -> env
    id -> path) do the same for one variant.

    ``skip_unavailable`` drops runs whose method cannot be built yet (controller module
    missing, no checkpoint) and records why in :attr:`Study.skipped`; otherwise such a run
    is an error. ``check_build`` constructs every (env, method, variant) controller once,
    so that bad controller options fail here rather than in a worker. ``only_variants``
    keeps just the named variants (each must be one of the file's), as if the others were
    not in it.
    """
    from studies import methods as M

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise StudyError(f"{where}: not valid TOML: {e}") from None
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        _fail(where, f"unknown top-level table(s) {sorted(unknown)}; known: {sorted(_TOP_KEYS)}")
    st = dict(doc.get("study", {}))
    profiles = doc.get("profiles", {})
    if profile is not None:
        if profile not in profiles:
            _fail(where, f"unknown profile {profile!r}; defined: {sorted(profiles)}")
        st.update(profiles[profile])
    st_file = dict(st)  # before the command line's overrides
    st.update(overrides or {})
    unknown = set(st) - _STUDY_KEYS
    if unknown:
        _fail(f"{where} [study]", f"unknown key(s) {sorted(unknown)}; known: {sorted(_STUDY_KEYS)}")
    for req in ("envs", "methods"):
        if req not in st:
            _fail(f"{where} [study]", f"missing required key {req!r}")
    envs = _as_list(st["envs"], f"{where} [study].envs")
    methods = _as_list(st["methods"], f"{where} [study].methods")
    seeds = _as_list(st.get("seeds", [0]), f"{where} [study].seeds", int)
    episodes = _int(st.get("episodes", 20), f"{where} [study].episodes", 1)
    base = _int(st.get("eval_seed_base", HELD_OUT_SEED_BASE), f"{where} [study].eval_seed_base")
    repeats = _int(st.get("repeats", 1), f"{where} [study].repeats", 1)
    record = _int(st.get("record", 0), f"{where} [study].record")
    for e in envs:
        if e not in safenav.ENV_IDS:
            _fail(f"{where} [study].envs", f"unknown environment {e!r}; known: "
                                           f"{list(safenav.ENV_IDS)}")
    for m in methods:
        if not M.is_known(m):
            _fail(f"{where} [study].methods", f"unknown method {m!r}; known: {M.known_methods()}")
    if len(set(envs)) != len(envs) or len(set(methods)) != len(methods):
        _fail(f"{where} [study]", "envs and methods must not repeat")

    # Tables may name any environment or method of the file's own [study] (or its
    # profile): a command line that narrows the study (--envs, --methods) keeps them valid.
    def file_names(key: str, current: list[str]) -> set[str]:  # [study], profile, CLI
        return {*current, *(x for table in (doc.get("study", {}), st_file)
                            for x in _as_list(table.get(key, []), f"{where} [study].{key}"))}

    file_envs, file_methods = file_names("envs", envs), file_names("methods", methods)
    env_opts = doc.get("env_options", {})
    for e in env_opts:
        if e not in file_envs:
            _fail(f"{where} [env_options]", f"options for {e!r}, which is not in study.envs")
    meth_opts = doc.get("method_options", {})
    for m in meth_opts:
        if m not in file_methods:
            _fail(f"{where} [method_options]", f"options for {m!r}, which is not in "
                                               f"study.methods")
    ckpts = _deep_merge(extra_checkpoints or {}, doc.get("checkpoints", {}))
    for m, table in ckpts.items():
        if not M.is_learned(m):
            _fail(f"{where} [checkpoints]", f"{m!r} is not a learned method; learned: "
                                            f"{list(M.LEARNED)}")
        if not isinstance(table, dict):
            _fail(f"{where} [checkpoints.{m}]", "must be a table env_id -> path")
    recipes = _check_recipes(doc.get("recipes", {}), f"{where} [recipes]", file_envs)

    variants = doc.get("variants", [{"name": "default"}])
    if not isinstance(variants, list) or not variants:
        _fail(f"{where} [[variants]]", "must be a non-empty array of tables")
    names = []
    for i, v in enumerate(variants):
        vw = f"{where} [[variants]] #{i + 1}"
        if "name" not in v:
            _fail(vw, "missing 'name'")
        bad = set(v) - _VARIANT_KEYS
        if bad:
            _fail(vw, f"unknown key(s) {sorted(bad)}; known: {sorted(_VARIANT_KEYS)}")
        # A variant's restriction must name what exists and what the file's own study (or
        # its profile) names: a name missing there would be dropped without a row. It is
        # not checked against the narrowed study, so a profile or --methods may narrow the
        # study without editing every variant.
        for key, allowed, own in (("envs", list(safenav.ENV_IDS), file_envs),
                                  ("methods", M.known_methods(), file_methods)):
            for x in _as_list(v.get(key, []), f"{vw}.{key}"):
                if x not in allowed:
                    _fail(vw, f"unknown {key[:-1]} {x!r}; known: {allowed}")
                if x not in own:
                    _fail(vw, f"{key} names {x!r}, which is not in the file's study.{key} "
                              f"{sorted(own)}: a variant can only narrow the study; add "
                              f"{x!r} to [study].{key}")
        if not isinstance(v.get("optional", False), bool):
            _fail(vw, f"optional must be true or false, got {v['optional']!r}")
        if not isinstance(v.get("retrain", False), bool):
            _fail(vw, f"retrain must be true or false, got {v['retrain']!r}")
        _check_train_table(v.get("train", {}), f"{vw}.train")
        _check_recipes(v.get("recipes", {}), f"{vw}.recipes")
        for k, s in v.get("model_scale", {}).items():
            if not isinstance(s, int | float) or not s > 0:
                _fail(vw, f"model_scale.{k} must be a positive factor, got {s!r}")
        names.append(v["name"])
    if len(set(names)) != len(names):
        _fail(f"{where} [[variants]]", f"variant names must be unique, got {names}")
    if only_variants is not None:
        for n in only_variants:
            if n not in names:
                _fail(where, f"{n!r} is not a variant of the study; its variants are {names}")
        variants = [v for v in variants if v["name"] in only_variants]
        names = [v["name"] for v in variants]

    runs: list[RunSpec] = []
    skipped: list[tuple[str, str]] = []
    missing: list[tuple[str, str]] = []
    missing_v: list[tuple[str, str, str]] = []
    built: set[tuple] = set()
    for env_id in envs:
        for method in methods:
            for v in variants:
                if v.get("envs") and env_id not in v["envs"]:
                    continue
                if v.get("methods") and method not in v["methods"]:
                    continue
                vw = f"{where} (env {env_id}, method {method}, variant {v['name']})"
                raw_env = _deep_merge(env_opts.get(env_id, {}), v.get("env_options", {}))
                coerce_env_options(env_id, raw_env, vw)  # fails on an unknown option
                m_opts = _deep_merge(meth_opts.get(method, {}),
                                     v.get("method_options", {}).get(method, {}))
                v_ckpts = _deep_merge(
                    _deep_merge((variant_checkpoints or {}).get(v["name"], {}), ckpts),
                    v.get("checkpoints", {}))
                own = bool(v.get("train")) or v.get("retrain", False)
                recipe = {**recipes, **v.get("recipes", {})}.get(env_id)
                for s in seeds:
                    spec = RunSpec(env_id, method, v["name"], s, raw_env, m_opts,
                                   dict(v.get("model_scale", {})))
                    try:
                        spec = M.resolve(spec, v_ckpts, pretrained=not own,
                                         optional=v.get("optional", False), recipe=recipe)
                        if check_build and (env_id, method, v["name"], spec.checkpoint) \
                                not in built:
                            M.check_buildable(spec)
                            built.add((env_id, method, v["name"], spec.checkpoint))
                    except M.Unavailable as e:
                        if not skip_unavailable:
                            _fail(vw, str(e))
                        skipped.append((spec.label, str(e)))
                        if e.missing_checkpoint and e.missing_checkpoint not in missing:
                            missing.append(e.missing_checkpoint)
                        if e.missing_checkpoint:
                            trip = (v["name"], *e.missing_checkpoint)
                            if trip not in missing_v:
                                missing_v.append(trip)
                        continue
                    except StudyError:
                        raise
                    except Exception as e:  # a controller rejecting its options, etc.
                        _fail(vw, f"{type(e).__name__}: {e}")
                    runs.append(spec)
    _check_train_table(doc.get("train", {}), f"{where}: [train]", per_method=True)
    seeds_eval = tuple(base + i for i in range(episodes))
    return Study(name=str(st.get("name", "study")), runs=tuple(runs), episode_seeds=seeds_eval,
                 repeats=repeats, record=min(record, episodes), envs=tuple(envs),
                 methods=tuple(methods), variants=tuple(names), source=text,
                 path=None if where.startswith("<") else where, profile=profile,
                 description=str(st.get("description", "")), train=dict(doc.get("train", {})),
                 skipped=tuple(skipped), missing_checkpoints=tuple(missing),
                 variant_train={v["name"]: dict(v.get("train", {})) for v in variants},
                 missing_by_variant=tuple(missing_v))
