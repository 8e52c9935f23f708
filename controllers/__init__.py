"""Interchangeable controllers behind one protocol: ``reset(seed)`` and ``act(obs, info)``.

``controllers.make(name, env, **config)`` builds a registered controller:

- ``nominal`` — go-to-goal controller for the environment's model;
- ``cbf_qp`` — CBF-QP safety filter (Clarabel) over the nominal controller;
- ``mpc_cbf`` — receding-horizon MPC with discrete-time CBF constraints (CasADi);
- ``policy`` — a learned policy from a checkpoint (``checkpoint=path``);
- ``shielded`` — a safety filter over any other controller (``inner=controller``).

Implementations are imported lazily, so ``import controllers`` stays cheap.
"""

from __future__ import annotations

from importlib import import_module

__all__ = ["MPCCBF", "REGISTRY", "CBFQPConfig", "CBFQPFilter", "FilterResult", "MPCConfig", "make"]

REGISTRY: dict[str, str] = {
    "nominal": "controllers.nominal:make_nominal",
    "cbf_qp": "controllers.cbf_qp:make_cbf_qp",
    "mpc_cbf": "controllers.mpc_cbf:make_mpc_cbf",
    "policy": "controllers.policy:PolicyController",
    "shielded": "controllers.cbf_qp:make_shielded",
}


def make(name: str, env, **config):
    """Build the controller registered as ``name`` for ``env``."""
    if name not in REGISTRY:
        raise KeyError(f"unknown controller {name!r}; known: {sorted(REGISTRY)}")
    module, attr = REGISTRY[name].split(":")
    return getattr(import_module(module), attr)(env, **config)


_LAZY = {"CBFQPFilter": "controllers.cbf_qp", "CBFQPConfig": "controllers.cbf_qp",
         "FilterResult": "controllers.cbf_qp", "MPCCBF": "controllers.mpc_cbf",
         "MPCConfig": "controllers.mpc_cbf"}


def __getattr__(name: str):
    """Lazy access to the filter classes (``controllers.CBFQPFilter`` etc.)."""
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'controllers' has no attribute {name!r}")
