"""Learned methods through the runner (policy, shielded, stochastic) and the calibration
study end to end, on a tiny checkpoint trained in seconds."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

learners = pytest.importorskip("learners")
pytest.importorskip("controllers.policy")

from studies import calibration  # noqa: E402
from studies.runner import run_study  # noqa: E402
from studies.spec import StudyError, parse_study  # noqa: E402

NAV = "safenav/Nav2D-v0"


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny_cac")
    learners.train(env=NAV, method="cac", seed=0, steps=400, out=out, progress=False,
                   learning_starts=100, stage2_critic_warmup=5, num_envs=4,
                   actor_hidden=(16,), critic_hidden=(16,), batch_size=32,
                   updates_per_step=1.0, env_kwargs={"max_steps": 60})
    return out


def _study(ckpt, methods, extra=""):
    return f"""
[study]
name = "learned"
envs = ["{NAV}"]
methods = {json.dumps(methods)}
episodes = 3
[env_options."{NAV}"]
max_steps = 60
[checkpoints.cac]
"{NAV}" = "{ckpt}"
{extra}
"""


def test_learned_and_shielded_rows(tiny_checkpoint, tmp_path):
    study = parse_study(_study(tiny_checkpoint, ["cac", "cac+shield"]))
    assert study.runs[0].checkpoint_sha256 and study.runs[0].checkpoint == str(tiny_checkpoint)
    rows = run_study(study, tmp_path, workers=1, progress=False, log=lambda *_: None)
    assert list(rows.method) == ["cac"] * 3 + ["cac+shield"] * 3
    shielded = rows[rows.method == "cac+shield"]
    assert (shielded.outcome != "collision").all()  # the CBF-QP shield keeps it safe
    assert (shielded.cbf_violations == 0).all()
    assert (rows[rows.method == "cac"].interventions == 0).all()


def test_certificate_filtered_rows(tiny_checkpoint, tmp_path):
    extra = '[method_options."cac+cert"]\nthreshold = 1.0\nsamples = 4\n'
    study = parse_study(_study(tiny_checkpoint, ["cac", "cac+cert"], extra))
    rows = run_study(study, tmp_path, workers=1, progress=False, log=lambda *_: None)
    assert list(rows.method) == ["cac"] * 3 + ["cac+cert"] * 3
    filtered = rows[rows.method == "cac+cert"]
    # threshold 1.0 sends every step to the critic; most pick a sample over the mean action.
    assert (filtered.interventions > 0).all() and (filtered.solver_failures == 0).all()
    # A bare policy file has no critic: the study says so before anything runs.
    npz = tmp_path / "policy.npz"
    npz.write_bytes((tiny_checkpoint / "policy.npz").read_bytes())
    with pytest.raises(StudyError, match="needs the safety critic of a training checkpoint"):
        parse_study(_study(npz, ["cac+cert"]))


def test_run_directory_fingerprint_covers_the_evaluated_files_only(tiny_checkpoint, tmp_path):
    # Averaging or selecting a run's snapshots writes next to its policy.npz: the rows
    # already evaluated from the run directory must stay valid (their run hash unchanged),
    # while a changed policy or critic checkpoint must invalidate them.
    run = tmp_path / "run"
    shutil.copytree(tiny_checkpoint, run)

    def run_hash():
        return parse_study(_study(run, ["cac"])).runs[0].run_hash

    before = run_hash()
    (run / "policy_averaged.npz").write_bytes((run / "policy.npz").read_bytes())
    (run / "selection").mkdir()
    (run / "selection" / "table.md").write_text("| x |\n")
    with (run / "log.csv").open("a") as f:
        f.write("appended\n")
    assert run_hash() == before
    for name in ("policy.npz", "checkpoint.pt"):
        original = (run / name).read_bytes()
        (run / name).write_bytes(original + b"\0")
        assert run_hash() != before, name
        (run / name).write_bytes(original)
    assert run_hash() == before


def test_checkpoint_for_wrong_seed_is_an_error(tiny_checkpoint):
    text = _study(tiny_checkpoint, ["cac"]).replace(
        f'"{NAV}" = "{tiny_checkpoint}"', f'"{NAV}" = {{ "3" = "{tiny_checkpoint}" }}')
    with pytest.raises(StudyError, match="has no entry for seed 0"):
        parse_study(text)


def test_calibration_end_to_end(tiny_checkpoint, tmp_path):
    cfg = tmp_path / "cal.toml"
    cfg.write_text(_study(tiny_checkpoint, ["cac"], "[method_options.cac]\nstochastic = true")
                   .replace("episodes = 3", "episodes = 4\nrepeats = 3"))
    out = tmp_path / "cal"
    stats = calibration.main(["--config", str(cfg), "--out", str(out), "--workers", "1",
                              "--no-progress"])
    s = stats[f"{NAV}|cac"]
    assert s["start_states"] == 4 and s["rollouts"] == 12
    per_start = pd.read_csv(out / "calibration.csv")
    assert len(per_start) == 4 and (per_start.rollouts == 3).all()
    assert (per_start.variant == "default").all()
    assert -1.0 <= s["rate_reliability"] <= 1.0 or np.isnan(s["rate_reliability"])
    # the certificate is the critic's at each start state's first observation
    import gymnasium as gym

    env = gym.make(NAV, max_steps=60)
    obs = np.stack([env.reset(seed=int(x))[0] for x in per_start.seed])
    np.testing.assert_allclose(per_start.certificate, learners.certificate(tiny_checkpoint, obs))
    rows = pd.read_csv(out / "episodes.csv")
    first = rows[rows.seed == rows.seed.min()]
    assert first.repeat.tolist() == [0, 1, 2]
    assert first.return_r2.nunique() > 1  # the stochastic policy: repeats differ
    with np.load(out / "heatmap_Nav2D-v0_cac.npz") as z:
        assert z["certificate"].shape == (60, 60)
        assert np.isnan(z["certificate"]).any()  # obstacle interiors are masked
    assert (out / "figures" / "calibration_Nav2D-v0_cac.png").exists()
    assert (out / "figures" / "heatmap_Nav2D-v0_cac.pdf").exists()
    assert "python -m studies.calibration --config" in (out / "README.md").read_text()


def test_calibration_variant_filter_runs_only_the_named_variants(tiny_checkpoint, tmp_path):
    extra = (f'[method_options.cac]\nstochastic = true\n[[variants]]\nname = "again"\n'
             f'checkpoints = {{ cac = {{ "{NAV}" = "{tiny_checkpoint}" }} }}\n'
             f'[[variants]]\nname = "later"\noptional = true\n'
             f'checkpoints = {{ cac = {{ "{NAV}" = "{tmp_path / "not_trained"}" }} }}')
    cfg = tmp_path / "cal.toml"
    cfg.write_text(_study(tiny_checkpoint, ["cac"], extra)
                   .replace("episodes = 3", "episodes = 3\nrepeats = 2"))
    args = ["--config", str(cfg), "--workers", "1", "--no-progress"]
    stats = calibration.main([*args, "--out", str(tmp_path / "one"), "--variant", "again"])
    assert list(stats) == [f"{NAV}|cac|again"]
    rows = pd.read_csv(tmp_path / "one" / "episodes.csv")
    assert set(rows.variant) == {"again"} and len(rows) == 6
    assert "later" not in (tmp_path / "one" / "README.md").read_text()  # its skip note too
    with pytest.raises(SystemExit, match=r"'nope' is not a variant.*'again'"):
        calibration.main([*args, "--out", str(tmp_path / "two"), "--variant", "nope"])


@pytest.fixture
def no_shipped_weights(tmp_path, monkeypatch):
    """Pretend no weights are shipped, so that --train-missing has work to do."""
    import learners.checkpoint

    empty = tmp_path / "no_pretrained"
    empty.mkdir()
    monkeypatch.setattr(learners.checkpoint, "PRETRAINED_DIR", empty)


def test_sweep_trains_missing_variant_policies(tmp_path, no_shipped_weights):
    from studies import ablations

    cfg = tmp_path / "abl.toml"
    cfg.write_text(f"""
[study]
name = "abl"
envs = ["{NAV}"]
methods = ["cac", "safety_only"]
episodes = 2
[env_options."{NAV}"]
max_steps = 40
[train]
steps = 300
learning_starts = 100
stage2_critic_warmup = 2
num_envs = 4
actor_hidden = [8]
critic_hidden = [8]
batch_size = 16
progress = false
method = {{ safety_only = {{ steps = 200 }} }}
[[variants]]
name = "default"
[[variants]]
name = "alpha0=0.2"
env_options = {{ alpha0 = 0.2 }}
retrain = true
[[variants]]
name = "seed=1"
train = {{ seed = 1 }}
[[variants]]
name = "explore"
train = {{ env_options = {{ approach_start = [0.0, 0.5] }} }}
""")
    out = tmp_path / "abl"
    argv = ["--config", str(cfg), "--out", str(out), "--workers", "1", "--no-progress"]
    assert ablations.main(argv).empty  # no policies yet: everything skipped, nothing crashes
    # --variant trains and evaluates the named variant only; the full run below keeps it.
    one = ablations.main([*argv, "--train-missing", "--variant", "seed=1"])
    assert list(one.variant) == ["seed=1"] * 2
    assert sorted(p.name for p in (out / "policies" / "Nav2D-v0").iterdir()) == ["seed=1"]
    with pytest.raises(SystemExit, match=r"'nope' is not a variant.*'seed=1'"):
        ablations.main([*argv, "--variant", "nope"])
    # Two trainings at a time (each its own process), per-method budgets from [train].
    summary = ablations.main([*argv[:-3], "--workers", "2", "--no-progress", "--train-missing"])
    assert list(summary.variant) == ["default", "alpha0=0.2", "seed=1", "explore"] * 2
    for variant in ("default", "alpha0=0.2", "seed=1", "explore"):
        for method, steps in (("cac", 300), ("safety_only", 200)):
            run = json.loads((out / "policies" / "Nav2D-v0" / variant / method /
                              "config.json").read_text())
            assert run["steps"] == steps and run["method"] == method
    seeded = json.loads((out / "policies" / "Nav2D-v0" / "seed=1" / "cac" /
                         "config.json").read_text())
    assert seeded["seed"] == 1 and seeded["env_kwargs"].get("alpha0") is None
    trained = json.loads((out / "policies" / "Nav2D-v0" / "alpha0=0.2" / "cac" /
                          "config.json").read_text())
    assert trained["env_kwargs"]["alpha0"] == 0.2 and trained["env_kwargs"]["max_steps"] == 40
    # train.env_options change training only: the evaluation keeps the generator's starts.
    explore = json.loads((out / "policies" / "Nav2D-v0" / "explore" / "cac" /
                          "config.json").read_text())
    assert explore["env_kwargs"]["approach_start"] == [0.0, 0.5]
    # ... and the run records the evaluation's options, which studies.select validates on
    assert explore["eval_env_kwargs"] == {"max_steps": 40}
    assert seeded.get("eval_env_kwargs") is None  # no training-only options: env_kwargs
    resolved = json.loads((out / "resolved.json").read_text())
    assert "approach_start" not in json.dumps(
        [r for r in resolved["study"]["runs"] if r["variant"] == "explore"])
    assert (out / "table.md").exists() and (out / "figures" / "ablations_Nav2D-v0.png").exists()


def test_unknown_train_fields_fail_at_load():
    from studies.spec import StudyError, parse_study

    base = f"""
[study]
envs = ["{NAV}"]
methods = ["cac"]
"""
    with pytest.raises(StudyError, match=r"\[train\]: unknown TrainConfig field\(s\) \['stepz'\]"):
        parse_study(base + "[train]\nstepz = 3\n", check_build=False)
    with pytest.raises(StudyError, match=r"method.cac: unknown TrainConfig field"):
        parse_study(base + "[train]\nmethod = { cac = { nope = 1 } }\n", check_build=False)
    with pytest.raises(StudyError, match=r"method must be a table of per-method"):
        parse_study(base + "[train]\nmethod = 3\n", check_build=False)
    with pytest.raises(StudyError, match=r"env_options must be a table"):
        parse_study(base + '[[variants]]\nname = "v"\ntrain = { env_options = 1 }\n',
                    check_build=False)
    with pytest.raises(StudyError, match=r"#1.train: unknown TrainConfig field"):
        parse_study(base + '[[variants]]\nname = "v"\ntrain = { deltaa = 0.1 }\n',
                    check_build=False)


def test_a_variant_that_trains_never_falls_back_to_the_shipped_policy():
    """Variants with `train` or `retrain` need their own policy, even where one is shipped."""
    text = f"""
[study]
envs = ["{NAV}"]
methods = ["cac"]
episodes = 1
[[variants]]
name = "default"
[[variants]]
name = "delta=0.1"
train = {{ delta = 0.1 }}
[[variants]]
name = "alpha0=0.2"
env_options = {{ alpha0 = 0.2 }}
retrain = true
[[variants]]
name = "noisy"
env_options = {{ sensor = {{ noise_std = 0.05 }} }}
"""
    study = parse_study(text, skip_unavailable=True, check_build=False)
    assert [r.variant for r in study.runs] == ["default", "noisy"]  # the shipped cac
    assert study.missing_by_variant == (("delta=0.1", NAV, "cac"), ("alpha0=0.2", NAV, "cac"))
    assert any("trains its own policy" in why for _, why in study.skipped)
    with pytest.raises(StudyError, match="retrain must be true or false"):
        parse_study(text.replace("retrain = true", "retrain = 1"), check_build=False)


def test_compare_train_missing_trains_and_says_so(tmp_path, capsys, no_shipped_weights):
    from studies import compare

    cfg = tmp_path / "cmp.toml"
    cfg.write_text(f"""
[study]
name = "cmp"
envs = ["{NAV}"]
methods = ["nominal", "safety_only"]
episodes = 2
[env_options."{NAV}"]
max_steps = 40
[train]
steps = 200
learning_starts = 100
num_envs = 4
actor_hidden = [8]
critic_hidden = [8]
batch_size = 16
progress = false
""")
    out = tmp_path / "cmp"
    summary = compare.main(["--config", str(cfg), "--out", str(out), "--workers", "1",
                            "--no-progress", "--train-missing", "--no-figures"])
    assert list(summary.method) == ["nominal", "safety_only"]
    printed = capsys.readouterr().out
    assert "training a SHORT safety_only policy" in printed
    assert "SHORT policy trained by --train-missing" in (out / "README.md").read_text()


def test_parallel_trainings_report_every_failure_and_finish_the_rest(tmp_path):
    from studies.sweep import run_trainings

    small = dict(env=NAV, seed=0, steps=150, learning_starts=100, num_envs=4,
                 actor_hidden=(8,), critic_hidden=(8,), batch_size=16,
                 env_kwargs={"max_steps": 40})
    jobs = [dict(small, method="safety_only", out=tmp_path / "good"),
            dict(small, method="safety_only", out=tmp_path / "bad", tau=2.0)]
    lines = []
    with pytest.raises(RuntimeError, match=r"training failed for .*bad.*tau"):
        run_trainings(jobs, workers=2, log=lines.append)
    assert (tmp_path / "good" / "policy.npz").exists()
    assert any("FAILED" in line and "bad" in line for line in lines)
