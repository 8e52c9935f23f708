"""Robustness: success and collision against perturbations, for every method.

    python -m studies.robustness [--config FILE] [--profile quick] [--episodes N]
                                 [--methods a,b] [--backend local|ray] [--workers N]

The default study (``studies/configs/robustness.toml``) sweeps, each axis on its own with
the others at their defaults: range-sensor noise (``sensor_noise``, m), ocean-current
strength (``current``, m/s, AUV2D), the controllers' model mismatch (``mass`` and
``damping`` factors in the model the CBF-QP, the MPC-CBF and the shield use, 0.7-1.3;
AUV2D, whose model has those parameters) and obstacle density (``obstacles``, the mean
count per scene). Variants are named ``axis=value``; ``figures/robustness_<env>`` plots
each axis with 95% Wilson bands. Writes ``results/robustness/``.
"""

from __future__ import annotations

from pathlib import Path

from studies import sweep
from studies.figures import robustness_figures

CONFIG = Path(__file__).resolve().parent / "configs" / "robustness.toml"


def main(argv: list[str] | None = None):
    return sweep.main("robustness", __doc__, CONFIG, argv, figures=robustness_figures)


if __name__ == "__main__":
    main()
