"""Shipped weights: layout, loading through the public API, the slim checkpoint, errors;
and (slow) a short retraining that must reach a documented bar."""

import argparse
import json
import warnings

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch

import controllers
import learners
import safenav
from learners.checkpoint import shipped, shipped_recipes
from learners.reproduce import NAMED_RECIPES, install, read_log, recipe, summary_table

NAV = "safenav/Nav2D-v0"
AUV = "safenav/AUV2D-v0"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("tiny")
    learners.train(env=NAV, method="cac", seed=0, steps=400, out=out, progress=False,
                   learning_starts=100, stage2_critic_warmup=2, updates_per_step=0.5,
                   actor_hidden=(16,), critic_hidden=(16,), batch_size=32, num_envs=4)
    return out


def test_install_writes_the_shipped_layout_and_the_slim_critic_agrees(tiny_run, tmp_path):
    dest = install(tiny_run, NAV, "cac", dest_root=tmp_path)
    assert {p.name for p in dest.iterdir()} >= {"policy.npz", "checkpoint.pt", "config.json",
                                                "summary.json", "log.csv", "README.md"}
    env = gym.make(NAV)
    obs = np.stack([env.reset(seed=s)[0] for s in range(5)])
    full = learners.load_critic(tiny_run / "checkpoint.pt", env=env)
    slim = learners.load_critic(dest / "checkpoint.pt", env=env)
    np.testing.assert_allclose(slim.certificate(obs), full.certificate(obs), atol=1e-5)
    readme = (dest / "README.md").read_text()
    assert "learners.reproduce" in readme
    assert len(pd.read_csv(dest / "log.csv")) >= 1
    # the host that decides the arithmetic is recorded with the run and named in its README
    from learners.checkpoint import host_info
    host = json.loads((tiny_run / "summary.json").read_text())["host"]
    assert host == host_info() and set(host) == {"cpu", "machine", "torch_cpu_capability"}
    assert f"Trained on: {host['cpu']}" in readme
    assert learners.load_checkpoint(tiny_run / "checkpoint.pt")["host"] == host
    assert torch.load(dest / "checkpoint.pt", weights_only=True)["host"] == host


def test_readme_of_a_run_without_a_recorded_host(tiny_run, tmp_path):
    from learners.reproduce import write_readme

    dest = install(tiny_run, NAV, "cac", dest_root=tmp_path)
    s = json.loads((dest / "summary.json").read_text())
    s.pop("host")
    (dest / "summary.json").write_text(json.dumps(s))
    readme = write_readme(dest, NAV, "cac").read_text()
    assert "The host was not recorded" in readme and "Trained on:" not in readme


SHIPPED = [(e, None, m) for e, m in shipped()] + shipped_recipes()


def _id(case) -> str:
    env_id, name, method = case
    return f"{env_id.split('/')[-1]}-{name or 'default'}-{method}"


@pytest.mark.parametrize("case", SHIPPED, ids=_id)
def test_every_shipped_policy_loads_and_runs(case):
    env_id, name, method = case
    path = learners.pretrained(env_id, method, recipe=name)
    env = learners.make_env(path)
    assert env.spec.id == env_id
    ctrl = controllers.make("policy", env, checkpoint=path)
    rows = safenav.rollout(ctrl, env, [10**6])
    assert rows.outcome[0] in ("success", "collision", "timeout")
    assert np.isfinite(learners.load_critic(path, env=env).certificate(env.reset(seed=0)[0]))
    recipe(env_id, method, name)  # every shipped policy has its recipe


@pytest.mark.parametrize("case", SHIPPED, ids=_id)
def test_every_shipped_policy_was_trained_by_its_recipe(case):
    import json

    env_id, name, method = case
    path = learners.pretrained(env_id, method, recipe=name)
    config = json.loads((path / "config.json").read_text())
    assert config["env_id"] == env_id and config["method"] == method
    for key, value in recipe(env_id, method, name).items():
        value = json.loads(json.dumps(value))  # tuples as the JSON lists of config.json
        assert config[key] == value, f"{env_id} {method}: {key} {config[key]} != recipe {value}"
    readme = (path / "README.md").read_text()
    assert f"--methods {method}" in readme and ("--recipe" in readme) == (name is not None)


def test_a_recipe_policy_needs_its_environment_options(tmp_path):
    """A policy trained with a DVL is made for velocity_obs='both': make_env gives that
    environment, and the default one fails with a message saying how to make it."""
    import shutil

    run = tmp_path / "run"
    learners.train(env=AUV, method="safety_only", seed=0, steps=200, out=run, progress=False,
                   learning_starts=50, updates_per_step=0.25, actor_hidden=(8,),
                   critic_hidden=(8,), batch_size=16, num_envs=2,
                   env_kwargs={"velocity_obs": "both", "approach_start": [0.2, 2.0]},
                   eval_env_kwargs={"velocity_obs": "both"})
    env = learners.make_env(run)
    assert env.unwrapped.config.velocity_obs == "both"
    assert env.unwrapped.config.approach_start is None  # training-only options left out
    assert learners.make_env(run, max_steps=50).unwrapped.config.max_steps == 50
    controllers.make("policy", env, checkpoint=run)
    with pytest.raises(ValueError, match=r"made for gymnasium\.make\('safenav/AUV2D-v0', "
                       r"velocity_obs='both'\)"):
        controllers.make("policy", gym.make(AUV), checkpoint=run)
    dest = install(run, AUV, "safety_only", dest_root=tmp_path / "shipped",
                   recipe_name="paper")
    assert dest == tmp_path / "shipped" / "safenav__AUV2D-v0" / "paper" / "safety_only"
    text = (dest / "README.md").read_text()
    assert "--recipe paper --methods safety_only" in text
    assert "velocity_obs='both'" in text and "learners.make_env" in text
    shutil.rmtree(run)


def test_recipe_lookup_errors_name_what_exists():
    # AUV2D's default is the DVL-annealed recipe; the paper's is kept by name
    assert recipe(AUV, "cac")["cert_tolerance"] == 0.05
    assert recipe(AUV, "cac")["eval_env_kwargs"] == {"velocity_obs": "both"}
    assert recipe(AUV, "unrestricted").get("cert_tolerance") is None
    assert recipe(AUV, "cac", "paper") == {"seed": 0, "steps": 800_000, "num_envs": 32,
                                          "tau": 0.02}
    assert recipe(NAV, "cac").get("eval_env_kwargs") is None
    # gamma997: the baselines share CAC's seed and training; safety_only gets Stage 1's budget
    g = {m: recipe(AUV, m, "gamma997") for m in ("cac", "safety_only", "goal_only",
                                                   "balanced", "unrestricted")}
    assert {c["seed"] for c in g.values()} == {21} and {c["gamma"] for c in g.values()} == {0.997}
    assert g["safety_only"]["steps"] == g["cac"]["stage1_fraction"] * g["cac"]["steps"]
    assert "cert_tolerance" not in g["unrestricted"] and g["unrestricted"]["stage2_lr_final"] == 0
    with pytest.raises(ValueError, match=r"no recipe named 'nope'; named recipes: "
                       r"\['forward_entropy', 'gamma997', 'paper'\]"):
        recipe(AUV, "cac", "nope")
    with pytest.raises(ValueError, match=r"recipe 'paper' has no \(safenav/Nav2D-v0"):
        recipe(NAV, "cac", "paper")
    with pytest.raises(ValueError, match="recipe must be None"):
        learners.pretrained(AUV, "cac", recipe="cac")


def test_reproduce_trains_the_methods_a_recipe_covers_by_default(monkeypatch):
    from learners import reproduce
    from learners.config import METHODS
    from learners.reproduce import covered_methods, main

    assert covered_methods([AUV], "gamma997") == list(METHODS)
    assert covered_methods([AUV], "paper") == list(METHODS)
    assert covered_methods([AUV], "forward_entropy") == ["cac"]
    assert covered_methods([NAV, AUV]) == list(METHODS)
    with pytest.raises(SystemExit):  # the recipe has no Nav2D policy: an error, no training
        main(["--recipe", "gamma997", "--env", NAV])
    # a recipe of one method trains that method alone
    monkeypatch.setitem(reproduce.NAMED_RECIPES, "one",
                        {(AUV, "goal_only"): recipe(AUV, "goal_only", "gamma997")})
    assert covered_methods([AUV], "one") == ["goal_only"]
    assert covered_methods([NAV], "one") == list(METHODS)  # none covered: the lookup says so
    with pytest.raises(SystemExit):
        main(["--recipe", "one", "--env", NAV])


@pytest.mark.parametrize("name", [None, *NAMED_RECIPES])
def test_recipe_command_lines_parse_back_to_the_config(name):
    """The command an installed README prints is one learners.train accepts, giving the
    recipe's configuration (forward_entropy's: a negative number in --action-low)."""
    import shlex

    from learners.reproduce import cli_command
    from learners.training import build_parser

    fields = recipe(AUV, "cac", name)
    config = {"seed": 13, "steps": 1_600_000, **fields}
    line = cli_command(AUV, "cac", config, fields)
    args = build_parser().parse_args(shlex.split(line)[3:])
    for key, value in fields.items():
        assert getattr(args, key) == value, key


def test_missing_pretrained_names_what_exists_and_how_to_train():
    with pytest.raises(FileNotFoundError, match=r"shipped: .*learners\.reproduce"):
        learners.pretrained("safenav/NoSuchEnv-v0", "cac")
    with pytest.raises(ValueError, match="unknown method"):
        learners.pretrained(NAV, "magic")


@pytest.mark.slow
def test_short_safety_training_reaches_the_documented_bar(tmp_path):
    """Regression bar for the training code: the Nav2D Stage-1 recipe, cut to 50k steps.

    The shipped CAC run logged, at 50k steps of Stage 1, a moving collision rate of 0.07
    and a mean certificate of 0.52 (its log.csv). The bar leaves room for seed noise:
    collision rate <= 0.25 and mean certificate >= 0.3 over the last logged window.
    """
    torch.set_num_threads(1)
    summary = learners.train(env=NAV, method="safety_only", seed=1, steps=50_000,
                             out=tmp_path, progress=False)
    log = pd.read_csv(tmp_path / "log.csv")
    assert summary["collision_rate"] <= 0.25
    assert log.certificate_mean.iloc[-500:].mean() >= 0.3


def test_summary_lists_every_shipped_policy_with_its_cost():
    t = summary_table()
    assert len(t) == len(shipped()) + len(shipped_recipes())
    assert (t.updates > 0).all() and (t["wall min"] > 0).all()
    two = t.method.isin(["cac", "unrestricted"])
    assert t.loc[two, "cert end S2"].notna().all() and t.loc[~two, "cert end S2"].isna().all()
    # Eq. (3): no logged CAC step lowers the certificate to first order.
    assert (t.loc[t.method == "cac", "S2 step.g1<0"] == 0).all()
    # grouped by environment, each environment's default recipe first
    keys = list(zip(t.env, t.recipe != "default", t.recipe, t.method, strict=True))
    assert keys == sorted(keys)
    assert set(t.loc[t.env == "AUV2D-v0", "recipe"]) == {"default", "forward_entropy",
                                                          "gamma997", "paper"}


def test_summary_of_runs_outside_the_shipped_folder(tmp_path):
    """`--summary ROOT`: any folder of runs, each row naming its directory; a summary
    without timings (a recovered run) reads NaN there instead of failing."""
    import json
    import shutil

    from learners.checkpoint import PRETRAINED_DIR

    run = tmp_path / "policies" / "v1" / "cac"
    shutil.copytree(PRETRAINED_DIR / "safenav__Nav2D-v0" / "cac", run)
    s = json.loads((run / "summary.json").read_text())
    for k in ("wall_s", "env_steps_per_s", "overall_updates_per_s"):
        s.pop(k)
    (run / "summary.json").write_text(json.dumps(s))
    t = summary_table(tmp_path / "policies")
    shipped_row = summary_table().query("env == 'Nav2D-v0' and method == 'cac'").iloc[0]
    assert list(t.run) == ["v1/cac"] and t.method.iloc[0] == "cac"
    assert t[["wall min", "env steps/s", "updates/s"]].isna().all(axis=None)
    assert t["cert end S2"].iloc[0] == shipped_row["cert end S2"]
    assert "S2 anneal start" not in t  # a run without stage2_anneal_gate
    from learners.reproduce import read_log, success_share
    w = summary_table(tmp_path / "policies", success_window=(0, 100_000))
    assert w["train success 0-100,000"].iloc[0] == success_share(
        read_log(run / "log.csv"), 0, 100_000)
    gated = tmp_path / "policies" / "v2" / "cac"
    shutil.copytree(run, gated)
    (gated / "summary.json").write_text(json.dumps({**s, "stage2_anneal_start": 123_456}))
    t = summary_table(tmp_path / "policies")
    assert list(t.run) == ["v1/cac", "v2/cac"]
    assert np.isnan(t["S2 anneal start"].iloc[0]) and t["S2 anneal start"].iloc[1] == 123_456
    assert "S1 env steps" not in t  # no run with stage1_gate
    s1_gated = tmp_path / "gate" / "v3" / "cac"
    shutil.copytree(run, s1_gated)
    shutil.copytree(run, tmp_path / "gate" / "v1" / "cac")
    (s1_gated / "summary.json").write_text(json.dumps(
        {**s, "stage1_env_steps": 650_000, "stage1_gate_rate": 0.05123}))
    g = summary_table(tmp_path / "gate").set_index("run")
    assert g.loc["v3/cac", "S1 env steps"] == 650_000
    assert g.loc["v3/cac", "S1 gate rate"] == 0.051 and np.isnan(g.loc["v1/cac", "S1 env steps"])
    assert "threads" not in t  # every run on one update thread
    cfg = json.loads((gated / "config.json").read_text())
    (gated / "config.json").write_text(json.dumps({**cfg, "update_threads": 2}))
    t = summary_table(tmp_path / "policies")
    assert list(t.threads) == ["1 / 1", "1 / 2"]
    (gated / "config.json").write_text(json.dumps({**cfg, "update_threads": 2,
                                                   "single_critic_threads": 2}))
    t = summary_table(tmp_path / "policies")
    assert list(t.threads) == ["1 / 1 / 1", "1 / 2 / 2"]
    (gated / "config.json").write_text(json.dumps({**cfg, "update_threads": 2}))
    assert "cpu" not in t  # neither run names its host: nothing to tell apart
    (gated / "summary.json").write_text(json.dumps(
        {**s, "host": {"cpu": "Some CPU", "machine": "x86_64", "torch_cpu_capability": "AVX2"}}))
    t = summary_table(tmp_path / "policies")
    assert list(t.cpu) == ["not recorded", "Some CPU"]


def test_stage2_diagnostics_read_the_log():
    from learners.reproduce import stage2_diagnostics

    s1 = pd.DataFrame({"update": range(1, 11), "stage": "stage1", "certificate_mean": 0.9})
    s2 = pd.DataFrame({"update": range(11, 21), "stage": "stage2",
                       "certificate_mean": [0.8] * 5 + [0.6] * 5,
                       "step_dot_g1": [1.0] * 9 + [-1.0], "cos_g1_g2": -0.1})
    d = stage2_diagnostics(pd.concat([s1, s2]), window=5)
    assert d == {"cert end S1": 0.9, "cert end S2": 0.6, "S2 step.g1<0": 0.1,
                 "S2 cos(g1,g2)": -0.1}
    guarded = pd.concat([s1, s2.assign(recovery=[1, 0, 0, 1, 0, 0, 0, 0, 0, 0])])
    assert stage2_diagnostics(guarded, window=5)["S2 recovery"] == 0.2
    assert np.isnan(stage2_diagnostics(s1)["cert end S2"])


def test_saturation_diagnostics_flag_an_actor_that_saturated(capsys):
    from learners.reproduce import main, saturation_diagnostics

    # Stage 1, then two 10k-env-step blocks of Stage 2: a sound one and one whose entropy
    # plunged while the temperature climbed (the J1 recovery step's saturation)
    log = pd.DataFrame({"update": range(6),
                        "env_step": [0, 5_000, 10_000, 15_000, 20_000, 25_000],
                        "stage": ["stage1"] * 2 + ["stage2"] * 4,
                        "entropy": [1.0, -1.0, -2.0, -1.5, -150.0, -170.0],
                        "alpha": [0.2, 0.02, 0.02, 0.03, 45.0, 123456.0]})
    assert saturation_diagnostics(log) == {"S2 entropy min": -160.0, "S2 alpha max": 123000.0}
    # a block that holds every Stage-2 row: the median of all four
    assert saturation_diagnostics(log, block=100_000)["S2 entropy min"] == -76.0
    assert all(np.isnan(v) for v in saturation_diagnostics(log[log.stage == "stage1"]).values())
    with pytest.raises(SystemExit):
        main(["--saturation"])
    assert "--saturation needs --summary" in capsys.readouterr().err


def test_recovery_share_over_an_env_step_window():
    from learners.reproduce import parse_window, recovery_share

    log = pd.DataFrame({"stage": ["stage1"] * 2 + ["stage2"] * 6,
                        "env_step": [100, 200, 300, 400, 500, 600, 700, 800],
                        "recovery": [None, None, 1, 1, 0, 0, 0, 1]})
    assert recovery_share(log, 400, 800) == 0.25      # 400, 500, 600, 700: one of four
    assert np.isnan(recovery_share(log, 0, 300))                         # no Stage-2 rows
    assert np.isnan(recovery_share(log.drop(columns="recovery"), 0, 900))
    assert parse_window("800_000:1000000") == (800_000, 1_000_000)
    for bad in ("800000", "1000:800", "a:b", "-1:5"):
        with pytest.raises(argparse.ArgumentTypeError, match="START:END"):
            parse_window(bad)


def test_success_share_over_an_env_step_window_of_either_stage(capsys):
    from learners.reproduce import main, success_share

    log = pd.DataFrame({"stage": ["stage1"] * 4 + ["stage2"] * 2,
                        "env_step": [100, 200, 300, 400, 500, 600],
                        "success_rate": [0.0, 0.1, 0.2, 0.3, 0.9, 0.9]})
    assert success_share(log, 200, 400) == 0.15        # 200, 300: Stage-1 rows count
    assert success_share(log, 350, 550) == 0.6         # 400 (Stage 1) and 500 (Stage 2)
    assert np.isnan(success_share(log, 700, 900))      # a run that has not got that far
    with pytest.raises(SystemExit):
        main(["--success-window", "450000:600000"])     # only with --summary
    assert "--success-window needs --summary" in capsys.readouterr().err


def test_block_table_counts_blocks_from_stage2s_start(tmp_path, capsys):
    from learners.reproduce import block_table, main

    log = pd.DataFrame({"update": range(1, 9), "stage": ["stage1"] * 3 + ["stage2"] * 5,
                        "env_step": [100, 200, 300, 350, 400, 450, 500, 650],
                        "collision_rate": [0.1, 0.2, 0.3, 0.5, 0.7, 0.9, 0.2, 0.4],
                        "recovery": [None, None, None, 1, 0, 0, 1, 1]})
    t = block_table(log, block=100, columns=["collision_rate", "recovery"])
    # Stage 2 starts at env step 350; the blocks are [350 + 100 k, 350 + 100 (k + 1))
    assert list(t.index) == ["S2-300", "S2-200", "S2-100", "S2+0", "S2+100", "S2+300"]
    assert list(t["env steps"]) == [50, 150, 250, 350, 450, 650]
    assert list(t["rows"]) == [1, 1, 1, 2, 2, 1]
    np.testing.assert_allclose(t["collision_rate"], [0.1, 0.2, 0.3, 0.6, 0.55, 0.4])
    assert t["recovery"].iloc[:3].isna().all()
    np.testing.assert_allclose(t["recovery"].iloc[3:], [0.5, 0.5, 1.0])
    assert list(block_table(log, 100, ["collision_rate"], max_block=1).index)[-1] == "S2+0"
    assert list(block_table(log, 100_000, ["collision_rate"]).index) == ["S2-100k", "S2+0k"]
    single = block_table(log.assign(stage="single"), 200, ["collision_rate"])
    assert list(single["env steps"]) == [0, 200, 400, 600]
    assert list(single.index) == ["0", "200", "400", "600"]
    with pytest.raises(ValueError, match=r"not log\.csv columns"):
        block_table(log, 100, ["collisions"])
    with pytest.raises(ValueError, match="positive"):
        block_table(log, 0)
    log.to_csv(tmp_path / "log.csv", index=False)
    main(["--blocks", str(tmp_path), "--block-size", "100", "--columns", "collision_rate"])
    out = capsys.readouterr().out
    assert "| S2+0 | 350 | 2 | 0.600 |" in out
    with pytest.raises(SystemExit):
        main(["--blocks", str(tmp_path / "missing")])


def test_read_log_types_the_stage2_status_column_without_guessing(tmp_path):
    # Stage 1 leaves `restricted_status` empty for a long stretch: pandas' chunked type
    # guessing would see floats first, then text (and warn); read_log reads it as text.
    n1, n2 = 300_000, 10
    log = pd.DataFrame({
        "update": np.arange(n1 + n2),
        "stage": ["stage1"] * n1 + ["stage2"] * n2,
        "restricted_status": [""] * n1 + ["recovery", "optimal"] * (n2 // 2),
    })
    log.to_csv(tmp_path / "log.csv", index=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read = read_log(tmp_path / "log.csv")
    s2 = read[read.stage == "stage2"].restricted_status
    assert list(s2[:2]) == ["recovery", "optimal"]
    assert read.restricted_status[:n1].isna().all()


def test_compare_runs_finds_where_two_runs_part(tiny_run, tmp_path):
    import shutil

    from learners.reproduce import compare_runs, main

    shipped_like = install(tiny_run, NAV, "cac", dest_root=tmp_path / "shipped")  # 1 row in 50
    same = compare_runs(tiny_run, shipped_like)
    assert same["first differing update"] is None
    assert same["columns that part (first update)"] == {}
    assert same["log rows compared"] == len(pd.read_csv(shipped_like / "log.csv"))
    assert same["policy files compared"] == same["policy files equal"] == 1
    other = tmp_path / "other"
    shutil.copytree(tiny_run, other)
    log = pd.read_csv(other / "log.csv")
    log.loc[log["update"] == 3, "q1_loss"] += 1.0
    log.to_csv(other / "log.csv", index=False)
    with np.load(other / "policy.npz") as d:
        arrays = dict(d)
    arrays["layer0_bias"] = arrays["layer0_bias"] + 1.0
    np.savez(other / "policy.npz", **arrays)
    parted = compare_runs(tiny_run, other)
    assert parted["first differing update"] == 3 and parted["policy files equal"] == 0
    assert parted["columns that part (first update)"] == {"q1_loss": 3}
    (other / "policy.npz").unlink()  # a run still training: only the files both hold
    fewer = compare_runs(tiny_run, other)["policy files compared"]
    assert fewer == parted["policy files compared"] - 1
    main(["--compare", str(tiny_run), str(other)])


def test_snapshot_steps_measure_how_far_the_actor_moved(tiny_run, tmp_path, capsys):
    import shutil

    from learners.reproduce import main, snapshot_steps

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    (run / "snapshots").mkdir(exist_ok=True)
    for old in (run / "snapshots").glob("*.npz"):
        old.unlink()
    with np.load(run / "policy.npz") as d:
        arrays = dict(d)
    n_bias = arrays["layer0_bias"].size
    np.savez(run / "snapshots" / "policy_000000100.npz", **arrays)
    np.savez(run / "snapshots" / "policy_000000399.npz",
             **{**arrays, "layer0_bias": arrays["layer0_bias"] + 2.0})
    t = snapshot_steps(run)  # Stage 2 of the 400-step tiny run starts at env step 200
    assert list(t.index) == [399] and t.stage.iloc[0] == "stage2"
    assert t.distance.iloc[0] == pytest.approx(2.0 * np.sqrt(n_bias))
    main(["--snapshot-steps", str(run)])
    assert f"| 399 | stage2 | {2.0 * np.sqrt(n_bias):.2f} |" in capsys.readouterr().out
    (run / "snapshots" / "policy_000000100.npz").unlink()
    with pytest.raises(ValueError, match="two or more"):
        snapshot_steps(run)


def test_replay_outcomes_count_the_episode_ends_in_ring_order(tmp_path, capsys):
    from learners.reproduce import main, replay_outcomes

    run = tmp_path / "paused"  # 300 transitions into a ring of 200: it has wrapped
    learners.train(env=NAV, method="cac", seed=0, steps=400, out=run, progress=False,
                   stop_at=300, buffer_size=200, learning_starts=100, stage2_critic_warmup=2,
                   updates_per_step=0.5, actor_hidden=(16,), critic_hidden=(16,),
                   batch_size=32, num_envs=4, env_kwargs={"max_steps": 20})
    with np.load(run / "replay.npz") as d:
        pos, size, ends = int(d["pos"]), int(d["size"]), {k: d[k] for k in
                                                          ("goal", "collision", "truncated")}
    assert size == 200 and pos == 100
    recent = (pos - 1 - np.arange(50)) % size
    got = replay_outcomes(run, last=50)
    assert got == {"transitions": 50, **{k: int(v[recent].sum()) for k, v in ends.items()}}
    assert replay_outcomes(run)["truncated"] == int(ends["truncated"].sum()) > 0
    main(["--replay", str(run), "--replay-last", "50"])
    out = capsys.readouterr().out
    assert f"| {run} | all | 200 |" in out and f"| {run} | last 50 | 50 |" in out
    with pytest.raises(SystemExit):
        main(["--replay", str(tmp_path / "nowhere")])
