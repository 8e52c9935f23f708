"""studies.select: choosing the deployed snapshot of a run on validation scenes."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pandas as pd
import pytest

from studies import select
from studies.spec import HELD_OUT_SEED_BASE, StudyError, parse_study

ENV = "safenav/Nav2D-v0"


def test_rule_maximises_success_minus_collision_with_documented_ties():
    s = pd.DataFrame({
        "steps": [100, 200, 300, 400, 500],
        "success": [0.90, 0.95, 0.93, 0.93, 0.10],
        "collision": [0.02, 0.05, 0.03, 0.01, 0.00],
    })
    # scores 0.88, 0.90, 0.90, 0.92, 0.10: 400 wins outright
    assert select.choose(s)["steps"] == 400
    # equal scores: the lower collision rate wins (300 over 200) ...
    assert select.choose(s.drop(index=3))["steps"] == 300
    # ... then the later snapshot
    tie = pd.DataFrame({"steps": [100, 200], "success": [0.9, 0.9], "collision": [0.0, 0.0]})
    assert select.choose(tie)["steps"] == 200
    with pytest.raises(ValueError, match="no candidates"):
        select.choose(s.iloc[:0])


def test_rule_with_average_prefers_the_average_on_ties_only():
    s = pd.DataFrame({"steps": [100, 200, 200], "averaged": [False, False, True],
                      "success": [0.95, 0.90, 0.90], "collision": [0.02, 0.00, 0.00]})
    # scores 0.93, 0.90, 0.90: the better snapshot beats the average
    assert select.choose(s)["steps"] == 100
    # equal score and collision: the average, though a snapshot is as late
    pick = select.choose(s.drop(index=0))
    assert bool(pick["averaged"]) and pick["steps"] == 200
    # a lower collision rate still beats the average at equal score
    s.loc[2, ["success", "collision"]] = [0.92, 0.02]
    pick = select.choose(s.drop(index=0))
    assert not bool(pick["averaged"]) and pick["collision"] == 0.0


def test_toml_values_round_trip():
    value = {"sensor": {"noise_std": 0.1, "beams": 9, "on": True, "name": 'a "b"\\c'},
             "xs": [1.5, -2.0], "big": float("inf")}
    doc = tomllib.loads(f"v = {select._toml(value)}\n")
    assert doc["v"] == value
    with pytest.raises(StudyError, match="cannot write"):
        select._toml(None)


def _fake_run(tmp_path, env_kwargs):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(
        {"env_id": ENV, "method": "cac", "env_kwargs": env_kwargs}))
    return run


def test_selection_study_keeps_the_runs_env_options_and_refuses_held_out_seeds(tmp_path):
    run = _fake_run(tmp_path, {"max_steps": 50})
    cands = [(100, run / "snapshots" / "policy_000000100.npz"), (200, run / "policy.npz")]
    text = select.selection_study_text(run, cands, episodes=4, seed_base=10)
    doc = tomllib.loads(text)
    assert doc["env_options"][ENV] == {"max_steps": 50}
    assert [v["name"] for v in doc["variants"]] == ["000000100", "000000200"]
    assert doc["variants"][1]["checkpoints"] == {"cac": {ENV: str(run / "policy.npz")}}
    assert doc["study"]["eval_seed_base"] == 10 and doc["study"]["episodes"] == 4
    with pytest.raises(StudyError, match="held-out range"):
        select.selection_study_text(run, cands, episodes=10, seed_base=HELD_OUT_SEED_BASE - 5)
    with pytest.raises(StudyError, match="episodes must be >= 1"):
        select.selection_study_text(run, cands, episodes=0, seed_base=10)
    with pytest.raises(StudyError, match="no config\\.json"):
        select.selection_study_text(tmp_path, cands, episodes=1, seed_base=10)
    # no snapshots, no final policy: a message that says how to get them
    with pytest.raises(StudyError, match="policy_snapshot_every"):
        select.candidates(run)


def test_selection_validates_on_the_evaluation_env_not_the_training_only_options(tmp_path):
    # A run trained from exploring starts records the evaluation's options apart: the
    # snapshots are validated on those (the held-out scenes' starts), not on the starts
    # they were trained from.
    run = _fake_run(tmp_path, {"max_steps": 50, "approach_start": [0.0, 0.5]})
    cfg = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**cfg, "eval_env_kwargs": {"max_steps": 50}}))
    cands = [(200, run / "policy.npz")]
    doc = tomllib.loads(select.selection_study_text(run, cands, episodes=2, seed_base=10))
    assert doc["env_options"][ENV] == {"max_steps": 50}
    doc = tomllib.loads(select.selection_study_text(run, cands, 2, 10, {"max_steps": 70}))
    assert doc["env_options"][ENV] == {"max_steps": 70}  # --env-options replaces them
    with pytest.raises(SystemExit):
        select.main([str(run), "--env-options", "[1, 2]"])


def _tiny_cac_run(run, seed, snapshot_every):
    """A 1200-step CAC run on Nav2D (Stage 1: 300 steps) with policy snapshots."""
    import learners

    learners.train(env=ENV, method="cac", seed=seed, steps=1200, out=run, progress=False,
                   stage1_fraction=0.25,
                   learning_starts=300, stage2_critic_warmup=5, updates_per_step=1.0,
                   actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=64, num_envs=8,
                   env_kwargs={"max_steps": 40}, policy_snapshot_every=snapshot_every)
    return run


def test_select_snapshot_end_to_end(tmp_path):
    import gymnasium as gym

    import controllers
    import safenav  # noqa: F401  (registers the environments)

    run = _tiny_cac_run(tmp_path / "run", seed=0, snapshot_every=400)
    cands = select.candidates(run, after=0)
    assert [s for s, _ in cands] == sorted(s for s, _ in cands)
    assert len(select.candidates(run, after=cands[0][0])) == len(cands) - 1
    # by default only Stage-2 policies compete (Stage 1: 25% of 1200 steps)
    assert select.stage1_steps(run) == 300
    assert [s for s, _ in select.candidates(run)] == [s for s, _ in cands if s > 300]
    logs: list[str] = []
    record = select.select_snapshot(run, episodes=3, seed_base=20, after=0, workers=1,
                                    progress=False, log=logs.append)
    chosen = dict(cands)[record["env_steps"]]
    assert record["selected"] == str(chosen)
    assert (run / "policy_selected.npz").read_bytes() == chosen.read_bytes()
    assert json.loads((run / "selected.json").read_text()) == json.loads(json.dumps(record))
    table = pd.read_csv(run / "selection" / "table.csv")
    assert sorted(table["steps"]) == [s for s, _ in cands]
    assert (table["episodes"] == 3).all()
    best = select.choose(table)
    assert int(best["steps"]) == record["env_steps"]
    assert record["validation"]["score"] == pytest.approx(best["score"])
    # the validation episodes ran on the run's own environment options
    rows = pd.read_csv(run / "selection" / "episodes.csv")
    assert rows["steps"].max() <= 40 and sorted(set(rows["seed"])) == [20, 21, 22]
    env = gym.make(ENV, max_steps=40)
    obs, info = env.reset(seed=0)
    pi = controllers.make("policy", env, checkpoint=run / "policy_selected.npz")
    pi.reset(seed=0)
    assert env.action_space.contains(np.asarray(pi.act(obs, info), dtype=np.float32))
    # a second call resumes: no episode re-runs, the same choice is written
    assert any("episodes in" in line for line in logs)
    logs.clear()
    again = select.select_snapshot(run, episodes=3, seed_base=20, after=0, workers=1,
                                   progress=False, log=logs.append)
    assert again == record
    assert any("already done" in line for line in logs)
    assert not any("episodes in" in line for line in logs)


def test_parse_of_generated_study_builds_every_candidate(tmp_path):
    import learners

    run = tmp_path / "run"
    learners.train(env=ENV, method="cac", seed=1, steps=700, out=run, progress=False,
                   learning_starts=300, stage2_critic_warmup=5, updates_per_step=1.0,
                   actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=64, num_envs=8,
                   policy_snapshot_every=300)
    cands = select.candidates(run)
    study = parse_study(select.selection_study_text(run, cands, 2, 0))
    assert len(study.runs) == len(cands)


def test_select_with_average_validates_the_window_and_its_average(tmp_path):
    from controllers.policy import load_policy
    from learners.averaging import average_policy, averaging_window

    run = _tiny_cac_run(tmp_path / "run", seed=2, snapshot_every=150)
    steps = [s for s, _ in averaging_window(run)]   # snapshots land on whole vector steps
    assert len(steps) == 3 and 900 <= steps[0] and steps[-1] == 1200
    # an existing average of the same window is kept byte for byte (studies that evaluated
    # it keep their rows); one of another window is rewritten
    average_policy(run, command="made by hand")
    before = (run / "policy_averaged.npz").read_bytes()
    cands = select.window_candidates(run)
    assert [k for k, _ in cands] == [*steps, select.AVERAGED]
    assert (run / "policy_averaged.npz").read_bytes() == before
    average_policy(run, last_fraction=0.5)
    select.window_candidates(run)
    meta = load_policy(run / "policy_averaged.npz")[1]
    assert meta["averaged"]["env_steps"] == steps
    assert meta["command"] == f"python -m learners.averaging {run}"

    record = select.select_snapshot(run, episodes=3, seed_base=30, workers=1, progress=False,
                                    with_average=True, log=lambda *_: None)
    table = pd.read_csv(run / "validation" / "table.csv")
    assert list(table["variant"].astype(str)) == [*(f"{s:09d}" for s in steps), select.AVERAGED]
    best = select.choose(table)
    assert record["averaged"] == bool(best["averaged"])
    assert record["rule"] == select.RULE_WITH_AVERAGE
    chosen = dict(cands)[select.AVERAGED if record["averaged"] else record["env_steps"]]
    assert record["selected"] == str(chosen)
    assert (run / "policy_validated.npz").read_bytes() == chosen.read_bytes()
    assert json.loads((run / "validated.json").read_text()) == json.loads(json.dumps(record))
    assert set(record["candidates"]) == {*steps, select.AVERAGED}
    # the plain selection's files are not touched
    assert not (run / "selected.json").exists() and not (run / "selection").exists()
    with pytest.raises(StudyError, match="--after does not apply"):
        select.select_snapshot(run, episodes=3, seed_base=30, after=0, with_average=True)
