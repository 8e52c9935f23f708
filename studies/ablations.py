"""Ablations of CAC: the reward trade-off, Stage 1 only, unrestricted Stage 2, delta, alpha0.

    python -m studies.ablations [--config FILE] [--profile quick] [--train-missing] [--variant NAME]
                                [--episodes N] [--backend local|ray] [--workers N]

The default study (``studies/configs/ablations.toml``) evaluates, on the same held-out
scenes: ``balanced`` over its weight ``w`` of r1 (``w=...``), ``safety_only`` (Stage 1
only), ``unrestricted`` (Stage 2 without Eq. (3)), ``cac`` with the gradient enhancement
``cos(e, g1) >= delta`` (``delta=...``) and with the CBF decay ``alpha0`` (``alpha0=...``;
the policy is trained and evaluated with that decay). Every variant needs its own trained
policy: pass it in the variant's ``checkpoints`` table, or let ``--train-missing`` train
it with the study's ``[train]`` budget plus the variant's ``train`` overrides into
``results/ablations/policies/``. Variants without a policy are skipped with a note.
"""

from __future__ import annotations

from pathlib import Path

from studies import sweep
from studies.figures import ablation_figures

CONFIG = Path(__file__).resolve().parent / "configs" / "ablations.toml"


def main(argv: list[str] | None = None):
    return sweep.main("ablations", __doc__, CONFIG, argv, figures=ablation_figures)


if __name__ == "__main__":
    main()
