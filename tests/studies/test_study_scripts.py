"""The study scripts end to end at toy sizes, and the packaged study files."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

from studies import compare, figures
from studies.calibration import observations_at
from studies.spec import load_study

CONFIGS = sorted((Path(compare.__file__).parent / "configs").glob("*.toml"))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_packaged_study_files_parse(path):
    study = load_study(path, skip_unavailable=True, check_build=False)
    assert study.runs or study.skipped
    for profile in ("full", "quick"):
        if f"[profiles.{profile}]" in path.read_text():
            load_study(path, profile=profile, skip_unavailable=True, check_build=False)


def test_compare_skips_unavailable_and_writes_everything(tmp_path, capsys):
    out = tmp_path / "compare"
    summary = compare.main(["--episodes", "2", "--methods", "nominal,cbf_qp,cac",
                            "--envs", "safenav/Nav2D-v0", "--out", str(out), "--workers", "1",
                            "--no-progress"])
    printed = capsys.readouterr().out
    ran = list(summary.method)
    assert ran[:2] == ["nominal", "cbf_qp"]
    if "cac" not in ran:  # no weights here yet: skipped, and said so
        assert "skipped Nav2D-v0 cac s0: no checkpoint for cac" in printed
        assert "no checkpoint for cac" in (out / "README.md").read_text()
    for name in ("episodes.csv", "table.csv", "table.md", "table.tex", "resolved.json",
                 "README.md", "figures/latency.png", "figures/latency.pdf",
                 "figures/trajectories_Nav2D-v0.png"):
        assert (out / name).exists(), name
    assert "| nominal |" in (out / "table.md").read_text()
    assert "python -m studies.compare --episodes 2" in (out / "README.md").read_text()
    rows = pd.read_csv(out / "episodes.csv")
    assert set(rows.seed) == {1_000_000, 1_000_001}


def test_figures_skip_missing_inputs(tmp_path, capsys):
    assert figures.main(["--results", str(tmp_path)]) == []
    printed = capsys.readouterr().out
    for name in ("compare", "calibration", "robustness", "ablations", "cartpole"):
        assert f"skipped {name} figures" in printed


def test_observations_at_reproduces_the_environment():
    env = gym.make("safenav/Nav2D-v0")
    obs0, info = env.reset(seed=11)
    x, y, th = info["state"]
    obs, clear = observations_at(env, np.array([[x, y], [x + 0.3, y]]), np.array([th, th]))
    np.testing.assert_allclose(obs[0], obs0, atol=1e-6)
    assert clear[0] == pytest.approx(info["clearance"])
    np.testing.assert_allclose(env.unwrapped.state, info["state"])  # simulator restored
    assert not np.allclose(obs[1], obs0)


def test_robustness_figure_from_table(tmp_path):
    rows = []
    for v in ("sensor_noise=0.0", "sensor_noise=0.2", "default"):
        for m in ("nominal", "cbf_qp"):
            rows.append({"env": "safenav/Nav2D-v0", "method": m, "variant": v, "success": 0.5,
                         "success_lo": 0.3, "success_hi": 0.7, "collision": 0.1,
                         "collision_lo": 0.0, "collision_hi": 0.3})
    pd.DataFrame(rows).to_csv(tmp_path / "table.csv", index=False)
    written = figures.robustness_figures(tmp_path)
    assert [p.name for p in written] == ["robustness_Nav2D-v0.png", "robustness_Nav2D-v0.pdf"]


def test_calibration_figure_from_files(tmp_path):
    rng = np.random.default_rng(0)
    c = rng.random(40)
    pd.DataFrame({"env": "safenav/Nav2D-v0", "method": "cac", "seed": range(40),
                  "certificate": c, "safe_rate": np.clip(c + 0.1 * rng.normal(size=40), 0, 1),
                  "no_violation_rate": c, "success_rate": c, "rollouts": 5}
                 ).to_csv(tmp_path / "calibration.csv", index=False)
    (tmp_path / "stats.json").write_text(json.dumps({"safenav/Nav2D-v0|cac": {
        "spearman": 0.9, "spearman_lo": 0.8, "spearman_hi": 0.95, "auroc": 0.8}}))
    written = figures.calibration_figures(tmp_path)
    assert {p.name for p in written} == {"calibration_Nav2D-v0_cac.png",
                                         "calibration_Nav2D-v0_cac.pdf"}
    # a non-default variant gets its own figure beside the default's
    df = pd.read_csv(tmp_path / "calibration.csv")
    df["variant"] = "default"
    pd.concat([df, df.assign(variant="explore")]).to_csv(tmp_path / "calibration.csv",
                                                         index=False)
    names = {p.name for p in figures.calibration_figures(tmp_path)}
    assert {"calibration_Nav2D-v0_cac.png", "calibration_Nav2D-v0_cac_explore.png"} <= names
