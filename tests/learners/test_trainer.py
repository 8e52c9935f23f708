"""The trainer: critic targets at episode ends, Stage-2 do-no-harm, determinism."""

import json
import math

import numpy as np
import pandas as pd
import pytest
import torch
from torch.nn.utils import parameters_to_vector

import learners
from learners.config import TrainConfig
from learners.restricted import DEFAULT_TOLERANCES
from learners.trainer import Trainer

SMALL = dict(actor_hidden=(64, 64), critic_hidden=(64, 64), batch_size=64, num_envs=8)
ENV = "safenav/Nav2D-v0"


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _trainer(method="cac", **kw) -> Trainer:
    cfg = TrainConfig(env_id=ENV, method=method, steps=4000, **{**SMALL, **kw})
    return Trainer(cfg, None, progress=False)


def _batch(tr: Trainer, n: int = 8) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(0)
    f = lambda *s: torch.from_numpy(rng.uniform(-1, 1, s).astype(np.float32))  # noqa: E731
    flags = torch.zeros(n, dtype=torch.bool)
    return {
        "obs": f(n, tr.obs_dim),
        "action": f(n, tr.act_dim),
        "next_obs": f(n, tr.obs_dim),
        "r1": torch.rand(n),
        "r2": -torch.rand(n),
        "r_dense": torch.randn(n),
        "collision": flags.clone(),
        "goal": flags.clone(),
        "truncated": flags.clone(),
        "l_next": torch.rand(n) * 5,
    }


def _set_ends(t):
    # rows: 0 collision, 1 goal, 2 truncated, 3.. ordinary
    t["collision"][0] = True
    t["goal"][1] = True
    t["truncated"][2] = True
    return t


def test_safety_target_episode_ends():
    tr = _trainer(v1_target_action="mean")
    t = _set_ends(_batch(tr))
    g = tr.cfg.gamma
    y1, y2 = tr.targets(t)
    assert y2 is None  # Stage 1 trains no task critic
    with torch.no_grad():
        v_next = tr.q1_targ(t["next_obs"], tr.actor.act_mean(t["next_obs"])).min(0).values
    expected = t["r1"] + g * v_next
    expected[0] = t["r1"][0]  # collision: the future r1 is 0
    expected[1] = t["r1"][1] + g / (1 - g)  # goal: the future r1 is 1 forever
    torch.testing.assert_close(y1, expected)  # row 2: truncation bootstraps as usual


@pytest.mark.parametrize(
    ("method", "task_reward"), [("cac", "clf"), ("cac", "dense"), ("balanced", "clf")]
)
def test_task_target_episode_ends(method, task_reward):
    tr = _trainer(method, task_reward=task_reward, mix_weight=0.3)
    if method == "cac":
        tr.phase_index = 1  # Stage 2
    t = _set_ends(_batch(tr))
    g, w, b0 = tr.cfg.gamma, 0.3, tr.beta0
    state = tr.gen.get_state()
    _, y2 = tr.targets(t)
    tr.gen.set_state(state)
    with torch.no_grad():
        a, logp = tr.actor.sample(t["next_obs"], tr._noise(len(t["r1"])))
        soft = tr.q2_targ(t["next_obs"], a).min(0).values - tr.alpha * logp.float()
    if task_reward == "clf":
        r, v_end = t["r2"], -b0 * t["l_next"] / (1 - g)
    else:
        r, v_end = t["r_dense"], torch.zeros(len(t["r1"]))
    if method == "balanced":
        r = w * t["r1"] + (1 - w) * r
        v_end = w * torch.tensor([0.0, 1 / (1 - g)] + [0.0] * 6) + (1 - w) * v_end
    expected = r + g * soft
    expected[:2] = r[:2] + g * v_end[:2]  # collision and goal are absorbing
    torch.testing.assert_close(y2, expected)


def test_buffer_flags_follow_outcomes():
    tr = _trainer(env_kwargs={"max_steps": 15}, learning_starts=10_000)
    for _ in range(60):
        tr.collect(random_actions=True)
    b = tr.buffer
    n = b.size
    col, goal, trunc = b.collision[:n], b.goal[:n], b.truncated[:n]
    assert trunc.sum() > 0 and col.sum() > 0
    assert not np.any(col & goal) and not np.any(trunc & (col | goal))
    assert tr.n_episodes == int(col.sum() + goal.sum() + trunc.sum())


def _train_log(**kw) -> pd.DataFrame:
    s = learners.train(
        env=ENV,
        method=kw.pop("method", "cac"),
        seed=1,
        steps=1600,
        out=None,
        progress=False,
        learning_starts=400,
        stage2_critic_warmup=10,
        updates_per_step=1.0,
        **{**SMALL, **kw},
    )
    return pd.DataFrame(s["log"])


def _stage2_log(**kw) -> pd.DataFrame:
    log = _train_log(**kw)
    return log[(log["stage"] == "stage2") & log["step_dot_g1"].notna()]


@pytest.mark.parametrize("stage2_step", ["rmsprop", "sgd"])
def test_stage2_applied_step_does_no_harm(stage2_step):
    log = _stage2_log(stage2_step=stage2_step)
    assert len(log) >= 50
    assert log["step_dot_g1"].min() >= -1e-8
    assert (log["active"] == 1).any(), "no update with a binding constraint was exercised"
    assert (log["active"] == 0).any()
    active = log[log["active"] == 1]
    # Where the constraint binds, the applied step is orthogonal to g1 (to rounding).
    assert active["cos_step_g1"].abs().max() < 1e-6
    solved = {"optimal", "optimal_inaccurate"}
    assert set(log["restricted_status"]) <= solved | {s + DEFAULT_TOLERANCES for s in solved} | {
        f"degenerate:{c}" for c in ("g1_zero", "g2_zero", "parallel", "antiparallel")
    }


def test_stage2_enhancement_holds_for_sgd_step():
    delta = 0.3
    log = _stage2_log(stage2_step="sgd", delta=delta)
    assert (log["active"] == 1).any()
    assert log["cos_step_g1"].min() >= delta - 1e-6


def test_certificate_guard_ascends_j1_below_its_floor():
    """cert_tolerance: below the floor (Stage 1's final running certificate minus the
    tolerance) the step ascends J1 alone; above it, it is Eq. (3)'s step."""
    tr = _trainer(cert_tolerance=0.05)
    tr.phase_index = 1
    assert tr.phase == "stage2"
    t = _batch(tr, 64)
    tr.cert_ref, tr.cert_ema = 0.5, 0.1  # far below 0.5 - 0.05
    row = tr._stage2_actor(t)
    assert row["recovery"] == 1 and row["restricted_status"] == "recovery"
    assert row["step_dot_g1"] > 0 and row["cos_step_g1"] > 0
    assert row["cert_policy"] < 0.45
    tr.cert_ema = 0.9  # above the floor
    row = tr._stage2_actor(t)
    assert row["recovery"] == 0 and row["restricted_status"] != "recovery"
    assert row["step_dot_g1"] >= -1e-8
    # The floor is fixed at the first Stage-2 step from the Stage-1 running value.
    fresh = _trainer(cert_tolerance=0.05)
    fresh.phase_index = 1
    fresh.cert_ema = 0.7
    fresh._stage2_actor(t)
    assert fresh.cert_ref == 0.7


def test_collision_guard_ascends_j1_when_training_collisions_rise():
    """collision_guard: the reference is the training collision rate at the first Stage-2
    step; while the rate exceeds it by more than the margin the step ascends J1 alone."""
    from learners.trainer import _COLLISION, _SUCCESS

    tr = _trainer(collision_guard=0.1)
    tr.phase_index = 1
    t = _batch(tr, 64)
    ep = lambda code: (code, 0.0, 0.0, 0.0, 1.0)  # noqa: E731
    tr._episodes.extend([ep(_COLLISION)] * 2 + [ep(_SUCCESS)] * 8)
    row = tr._stage2_actor(t)
    assert tr.collision_ref == pytest.approx(0.2)
    assert row["recovery"] == 0 and row["restricted_status"] != "recovery"
    tr._episodes.extend([ep(_COLLISION)] * 3)  # 5 of 13: 0.38 > 0.2 + 0.1
    assert tr.episode_stats()["collision_rate"] == pytest.approx(5 / 13)
    row = tr._stage2_actor(t)
    assert row["recovery"] == 1 and row["restricted_status"] == "recovery"
    assert row["step_dot_g1"] > 0
    assert tr.collision_ref == pytest.approx(0.2)  # fixed at Stage 2's first step
    tr._episodes.extend([ep(_SUCCESS)] * 7)  # 5 of 20: 0.25, within the margin
    assert tr._stage2_actor(t)["recovery"] == 0
    with pytest.raises(ValueError, match="collision_guard"):
        TrainConfig(env_id=ENV, method="unrestricted", collision_guard=0.1)
    with pytest.raises(ValueError, match="collision_guard"):
        TrainConfig(env_id=ENV, method="cac", collision_guard=1.0)


def test_collision_guard_trains_logs_and_resumes(tmp_path):
    log = _stage2_log(collision_guard=0.0)
    assert set(log["recovery"]) <= {0, 1}
    rec = log[log["recovery"] == 1]
    assert set(rec["restricted_status"]) <= {"recovery"} and (rec["step_dot_g1"] > 0).all()
    from learners.checkpoint import save_checkpoint

    tr = _trainer(collision_guard=0.1)
    tr.collision_ref = 0.25
    save_checkpoint(tr, tmp_path / "checkpoint.pt", replay=True)
    fresh = _trainer(collision_guard=0.1)
    fresh.resume(tmp_path / "checkpoint.pt")
    assert fresh.collision_ref == 0.25


def test_certificate_guard_trains_and_logs_its_switch():
    log = _stage2_log(cert_tolerance=0.0, cert_ema_updates=20)
    assert set(log["recovery"]) <= {0, 1} and log["cert_policy"].notna().all()
    assert log["step_dot_g1"].min() >= -1e-8
    rec = log[log["recovery"] == 1]
    assert set(rec["restricted_status"]) <= {"recovery"} and (rec["step_dot_g1"] > 0).all()


def test_certificate_guard_is_off_by_default_and_validated():
    log = _stage2_log()
    assert log["cert_policy"].notna().all()
    assert "recovery" not in log or log["recovery"].isna().all()
    with pytest.raises(ValueError, match="cert_tolerance"):
        TrainConfig(env_id=ENV, method="unrestricted", cert_tolerance=0.05)
    with pytest.raises(ValueError, match="cert_tolerance"):
        TrainConfig(env_id=ENV, method="cac", cert_tolerance=1.5)
    with pytest.raises(ValueError, match="cert_ema_updates"):
        TrainConfig(env_id=ENV, method="cac", cert_ema_updates=0)


def test_unrestricted_step_is_the_plain_gradient():
    log = _stage2_log(method="unrestricted")
    assert set(log["restricted_status"]) == {"unrestricted"}
    # Where the restriction would bind, the plain (preconditioned) step harms J1 to first order.
    conflict = log[log["active"] == 1]
    assert len(conflict) > 0 and (conflict["step_dot_g1"] < 0).all()
    assert (log[log["active"] == 0]["step_dot_g1"] >= 0).all()


def test_two_seeded_runs_give_identical_logs(tmp_path):
    kw = dict(
        env=ENV,
        method="cac",
        seed=3,
        steps=1200,
        progress=False,
        learning_starts=300,
        stage2_critic_warmup=5,
        updates_per_step=1.0,
        **SMALL,
    )
    learners.train(out=tmp_path / "a", **kw)
    learners.train(out=tmp_path / "b", **kw)
    a = (tmp_path / "a" / "log.csv").read_bytes()
    b = (tmp_path / "b" / "log.csv").read_bytes()
    assert len(a.splitlines()) > 50
    assert a == b
    pa, pb = np.load(tmp_path / "a" / "policy.npz"), np.load(tmp_path / "b" / "policy.npz")
    for k in pa.files:
        if k != "metadata":
            np.testing.assert_array_equal(pa[k], pb[k])
    other = learners.train(out=tmp_path / "c", **{**kw, "seed": 4})
    assert (tmp_path / "c" / "log.csv").read_bytes() != a
    assert other["env_steps"] == 1200


@pytest.mark.parametrize("method", ["cac", "balanced"])
def test_two_update_threads_give_the_same_run_bit_for_bit(tmp_path, method):
    # cac: both critics and g1 / g2 side by side in Stage 2; balanced: both critics in its
    # single stage (train_safety_critic). The parallel halves must not change one bit.
    kw = dict(env=ENV, method=method, seed=5, steps=1200, progress=False,
              learning_starts=300, stage2_critic_warmup=5, updates_per_step=1.0,
              cert_tolerance=0.05 if method == "cac" else None, **SMALL)
    learners.train(out=tmp_path / "one", **kw)
    learners.train(out=tmp_path / "two", update_threads=2, **kw)
    a = (tmp_path / "one" / "log.csv").read_bytes()
    assert len(a.splitlines()) > 50
    assert (tmp_path / "two" / "log.csv").read_bytes() == a
    ca = torch.load(tmp_path / "one" / "checkpoint.pt", weights_only=True)
    cb = torch.load(tmp_path / "two" / "checkpoint.pt", weights_only=True)
    for net in ("actor", "q1", "q1_targ", "q2", "q2_targ"):
        for k, v in ca[net].items():
            assert torch.equal(v, cb[net][k]), (net, k)
    assert json.loads((tmp_path / "two" / "config.json").read_text())["update_threads"] == 2


def test_single_critic_threads_at_recipe_sizes_change_no_bit():
    # SMALL's tensors sit below torch's grain size, where no kernel splits its work: this
    # test uses the shipped AUV2D recipes' sizes, at which Stage 1's update runs on two
    # intra-op threads with single_critic_threads = 2 and Stage 2's on torch_threads (one,
    # its halves side by side with update_threads = 2). Neither may change a bit.
    sizes = dict(actor_hidden=(128, 128), critic_hidden=(128, 128, 128), batch_size=256,
                 num_envs=8, cert_tolerance=0.05, stage2_step="rmsprop")
    trs = [_trainer(update_threads=1, **sizes),
           _trainer(update_threads=2, single_critic_threads=2, **sizes)]
    threads = {1: [], 2: []}
    for tr in trs:
        while tr.buffer.size < 600:
            tr.collect(random_actions=True)
        for phase in (0, 1):
            tr.phase_index = phase
            for _ in range(25):
                tr.update()
            threads[tr.cfg.update_threads].append(torch.get_num_threads())
    assert threads == {1: [1, 1], 2: [2, 1]}
    one, two = trs
    for net in ("actor", "q1", "q2", "q1_targ", "q2_targ"):
        for (k, a), b in zip(getattr(one, net).state_dict().items(),
                             getattr(two, net).state_dict().values(), strict=True):
            assert torch.equal(a, b), (net, k)
    assert torch.equal(one.log_alpha, two.log_alpha)
    np.testing.assert_array_equal(one.rms_v, two.rms_v)
    assert one.cert_ema == two.cert_ema
    torch.set_num_threads(1)
    with pytest.raises(ValueError, match="single_critic_threads"):
        TrainConfig(env_id=ENV, single_critic_threads=0)


def test_update_threads_is_validated_and_a_worker_error_surfaces():
    with pytest.raises(ValueError, match="update_threads"):
        TrainConfig(env_id=ENV, update_threads=3)
    tr = _trainer(update_threads=2)
    done = []

    def fail():
        raise RuntimeError("worker half failed")

    with pytest.raises(RuntimeError, match="worker half failed"):
        tr._both(fail, lambda: done.append(1))
    assert done == [1]  # the other half ran to its end first
    assert tr._both(lambda: 1, None) == (1, None)


def test_every_method_runs_and_logs_its_stages():
    for method, stages in [
        ("safety_only", {"stage1"}),
        ("goal_only", {"single"}),
        ("balanced", {"single"}),
        ("cac", {"stage1", "stage2"}),
        ("unrestricted", {"stage1", "stage2"}),
    ]:
        s = learners.train(
            env=ENV,
            method=method,
            seed=0,
            steps=480,
            out=None,
            progress=False,
            learning_starts=160,
            stage2_critic_warmup=2,
            updates_per_step=0.5,
            **SMALL,
        )
        log = pd.DataFrame(s["log"])
        assert set(log["stage"]) == stages, method
        assert np.isfinite(log["q1_loss"]).all(), method
        if method != "safety_only":
            assert np.isfinite(log[log["stage"] != "stage1"]["q2_loss"]).all(), method
        assert math.isfinite(s["env_steps_per_s"])


def test_resume_continues_without_duplicating_updates(tmp_path):
    kw = dict(
        env=ENV,
        method="safety_only",
        seed=2,
        progress=False,
        learning_starts=160,
        updates_per_step=0.5,
        checkpoint_every=400,
        **SMALL,
    )
    learners.train(out=tmp_path, steps=800, **kw)  # as if interrupted at 800 steps
    first = pd.read_csv(tmp_path / "log.csv")
    state = learners.load_checkpoint(tmp_path)
    assert state["env_step"] == 800 and (tmp_path / "replay.npz").is_file()
    s = learners.train(out=tmp_path, steps=1200, resume=True, **kw)
    log = pd.read_csv(tmp_path / "log.csv")
    assert s["env_steps"] == 1200
    assert (np.diff(log["update"]) == 1).all() and log["update"].iloc[0] == 1
    assert log["update"].iloc[-1] == s["updates"] > first["update"].iloc[-1]
    pd.testing.assert_frame_equal(log.iloc[: len(first)], first)


def test_resume_rejects_a_different_configuration(tmp_path):
    kw = dict(
        env=ENV,
        seed=2,
        progress=False,
        learning_starts=160,
        updates_per_step=0.5,
        checkpoint_every=400,
        **SMALL,
    )
    learners.train(out=tmp_path, method="cac", steps=1200, **kw)
    with pytest.raises(ValueError, match="config differs"):
        learners.train(out=tmp_path, method="unrestricted", steps=1200, resume=True, **kw)
    with pytest.raises(ValueError, match="stage boundary"):
        learners.train(out=tmp_path, method="cac", steps=1600, resume=True, **kw)


@pytest.mark.slow
def test_stage1_learns_to_avoid_collisions(tmp_path):
    # ~5 min on this machine: the paper-size networks, 60k env steps of Stage 1 on Nav2D.
    s = learners.train(
        env=ENV, method="safety_only", seed=0, steps=60_000, out=tmp_path, progress=False
    )
    log = pd.read_csv(tmp_path / "log.csv")
    early = log[log["episodes"] >= 100].iloc[0]  # the first 100 episodes: mostly random
    assert early["collision_rate"] > 0.5
    assert s["collision_rate"] < 0.25
    c = learners.certificate(tmp_path, np.zeros((1, 21), np.float32))
    assert 0.0 < c[0] <= 1.05


def test_policy_snapshots_leave_the_run_unchanged_and_load(tmp_path):
    import gymnasium as gym

    import controllers
    import safenav  # noqa: F401  (registers the environments)

    kw = dict(env=ENV, method="cac", seed=3, steps=1200, progress=False, learning_starts=300,
              stage2_critic_warmup=5, updates_per_step=1.0, **SMALL)
    learners.train(out=tmp_path / "plain", **kw)
    learners.train(out=tmp_path / "snap", policy_snapshot_every=400, **kw)
    assert (tmp_path / "plain" / "log.csv").read_bytes() == \
        (tmp_path / "snap" / "log.csv").read_bytes()  # snapshots touch no state or RNG
    snaps = sorted((tmp_path / "snap" / "snapshots").glob("policy_*.npz"))
    steps = [int(p.stem.split("_")[1]) for p in snaps]
    assert len(snaps) >= 2 and steps == sorted(steps) and steps[-1] <= 1200
    assert not (tmp_path / "plain" / "snapshots").exists()
    env = gym.make(ENV)
    obs, info = env.reset(seed=0)
    pi = controllers.make("policy", env, checkpoint=snaps[0])
    pi.reset(seed=0)
    assert env.action_space.contains(np.asarray(pi.act(obs, info), dtype=np.float32))
    final = np.load(tmp_path / "snap" / "policy.npz")
    first = np.load(snaps[0])
    assert json.loads(str(first["metadata"]))["env_steps"] == steps[0]
    assert any(not np.array_equal(first[k], final[k]) for k in final.files if k != "metadata")


def _arrays(path):
    with np.load(path) as f:
        return {k: f[k] for k in f.files if k != "metadata"}


def test_actor_ema_is_deployment_only_and_averages_stage2(tmp_path):
    import gymnasium as gym

    import controllers
    import safenav  # noqa: F401  (registers the environments)

    kw = dict(env=ENV, method="cac", seed=4, steps=1200, progress=False, learning_starts=300,
              stage1_fraction=0.25, stage2_critic_warmup=5, updates_per_step=1.0,
              policy_snapshot_every=300, **SMALL)
    learners.train(out=tmp_path / "plain", **kw)
    learners.train(out=tmp_path / "ema", actor_ema=0.05, **kw)
    # the average touches no training state or RNG: the same log and final policy
    assert (tmp_path / "plain" / "log.csv").read_bytes() == \
        (tmp_path / "ema" / "log.csv").read_bytes()
    final = _arrays(tmp_path / "ema" / "policy.npz")
    ema = _arrays(tmp_path / "ema" / "policy_ema.npz")
    for k, v in _arrays(tmp_path / "plain" / "policy.npz").items():
        assert np.array_equal(final[k], v)
    assert any(not np.array_equal(ema[k], final[k]) for k in final)
    assert not (tmp_path / "plain" / "policy_ema.npz").exists()
    meta = json.loads(str(np.load(tmp_path / "ema" / "policy_ema.npz")["metadata"]))
    assert meta["actor_ema"] == 0.05 and meta["env_steps"] == 1200
    # EMA snapshots exist only from Stage 2 on (Stage 1: 300 env steps)
    ema_snaps = sorted((tmp_path / "ema" / "snapshots").glob("ema_*.npz"))
    assert ema_snaps and all(int(p.stem.split("_")[1]) > 300 for p in ema_snaps)
    env = gym.make(ENV)
    obs, info = env.reset(seed=0)
    pi = controllers.make("policy", env, checkpoint=tmp_path / "ema" / "policy_ema.npz")
    pi.reset(seed=0)
    assert env.action_space.contains(np.asarray(pi.act(obs, info), dtype=np.float32))
    # rate 1: the "average" is the live actor
    learners.train(out=tmp_path / "one", actor_ema=1.0, **kw)
    one = _arrays(tmp_path / "one" / "policy_ema.npz")
    last = _arrays(tmp_path / "one" / "policy.npz")
    assert all(np.allclose(one[k], last[k], rtol=0, atol=1e-7) for k in last)
    # a vanishing rate keeps the actor Stage 2 started from: the last Stage-1 snapshot
    learners.train(out=tmp_path / "tiny", actor_ema=1e-12, **kw)
    start = sorted((tmp_path / "tiny" / "snapshots").glob("policy_*.npz"))[0]
    assert int(start.stem.split("_")[1]) < 320   # taken at the end of Stage 1
    tiny, s1 = _arrays(tmp_path / "tiny" / "policy_ema.npz"), _arrays(start)
    assert all(np.allclose(tiny[k], s1[k], rtol=0, atol=1e-6) for k in s1)
    with pytest.raises(ValueError, match="actor_ema"):
        TrainConfig(env_id=ENV, actor_ema=1.5)


def test_resume_restores_the_actor_ema(tmp_path):
    # a single-stage method (its average starts at the first actor update): resuming a
    # two-stage run with more steps would move its stage boundary
    kw = dict(env=ENV, method="goal_only", seed=5, progress=False, learning_starts=300,
              updates_per_step=1.0, actor_ema=0.1, checkpoint_every=400, **SMALL)
    learners.train(out=tmp_path, steps=800, **kw)   # as if interrupted at 800 steps
    before = _arrays(tmp_path / "policy_ema.npz")
    assert learners.load_checkpoint(tmp_path)["actor_ema"] is not None
    t = Trainer(TrainConfig(env_id=ENV, steps=1200, **{
        k: v for k, v in kw.items() if k not in ("env", "progress")}))
    t.resume(tmp_path / "checkpoint.pt")
    restored = {f"layer{i}_{n}": getattr(lin, n).detach().numpy().astype(np.float32)
                for i, lin in enumerate(t.actor_ema.deterministic_layers())
                for n in ("weight", "bias")}
    assert all(np.array_equal(restored[k], before[k]) for k in before)
    # and the resumed run goes on averaging: its final average is a new one
    learners.train(out=tmp_path, steps=1200, resume=True, **kw)
    after = _arrays(tmp_path / "policy_ema.npz")
    assert any(not np.array_equal(after[k], before[k]) for k in before)


def test_stage2_lr_warmup_ramps_the_step_size_from_zero_at_stage2s_start():
    """stage2_lr_warmup: the Stage-2 step size is the schedule's value times
    min(1, (env_step - S2) / warmup); logged, it scales the step, and Stage 1 is untouched."""
    lr0, steps, warm = 3e-4, 1600, 400
    start = round(steps * 0.5)  # _stage2_log's default stage1_fraction
    log = _stage2_log(stage2_lr=lr0, stage2_lr_warmup=warm)
    expected = lr0 * np.clip((log["env_step"] - start) / warm, 0.0, 1.0)
    np.testing.assert_allclose(log["step_size"], expected, rtol=1e-12, atol=1e-18)
    assert log["step_size"].iloc[-1] == lr0 and log["step_size"].iloc[0] < 0.1 * lr0
    # with the anneal: the product of the two
    both = _stage2_log(stage2_lr=lr0, stage2_lr_final=0.0, stage2_lr_warmup=warm)
    anneal = lr0 * (1.0 - (both["env_step"] - start) / (steps - start))
    ramp = np.clip((both["env_step"] - start) / warm, 0.0, 1.0)
    np.testing.assert_allclose(both["step_size"], anneal * ramp, rtol=1e-12, atol=1e-18)
    # the first updates move the actor less than without the ramp, Stage 1 is the same run
    plain = _stage2_log(stage2_lr=lr0)
    moved = lambda lg: np.abs(lg["step_dot_g1"][lg["env_step"] < start + warm // 4]).sum()  # noqa: E731
    assert moved(log) < moved(plain)
    s1 = lambda **kw: _train_log(**kw).query("stage == 'stage1'").dropna(axis=1, how="all")  # noqa: E731
    pd.testing.assert_frame_equal(s1(stage2_lr_warmup=warm), s1())
    tr = _trainer(stage2_lr=1e-3, stage2_lr_warmup=1000)  # steps=4000, Stage 2 from 2000
    for env_step, lr in ((1000, 0.0), (2000, 0.0), (2250, 2.5e-4), (3000, 1e-3), (4000, 1e-3)):
        tr.env_step = env_step
        assert math.isclose(tr.stage2_step_size(), lr, rel_tol=1e-12, abs_tol=1e-18)
    for bad in (dict(stage2_lr_warmup=-1), dict(stage2_lr_warmup=2001),
                dict(stage2_lr_warmup=10.5), dict(stage2_lr_warmup=True),
                dict(method="goal_only", stage2_lr_warmup=100)):
        with pytest.raises(ValueError, match="stage2_lr_warmup"):
            _trainer(**bad)


def test_stage2_step_size_anneals_linearly_to_its_final_value():
    """stage2_lr_final: the step size is stage2_lr at Stage 2's start and falls linearly in
    env steps to stage2_lr_final at the last step; it is logged, and it scales the step."""
    lr0, steps = 3e-4, 1600
    log = _stage2_log(stage2_lr_final=0.0, stage2_lr=lr0)
    start = round(steps * 0.5)  # _stage2_log's default stage1_fraction
    expected = lr0 * (1.0 - (log["env_step"] - start) / (steps - start))
    np.testing.assert_allclose(log["step_size"], expected, rtol=1e-12, atol=1e-15)
    assert log["step_size"].iloc[0] > 0.9 * lr0 and log["step_size"].iloc[-1] < 0.02 * lr0
    # the last updates, at env step `steps`, move nothing
    assert (log[log["env_step"] == steps]["step_dot_g1"] == 0).all()
    tr = _trainer(stage2_lr=1e-3, stage2_lr_final=1e-4)  # steps=4000, Stage 2 from 2000
    for env_step, lr in ((0, 1e-3), (2000, 1e-3), (3000, 5.5e-4), (4000, 1e-4), (9999, 1e-4)):
        tr.env_step = env_step
        assert math.isclose(tr.stage2_step_size(), lr, rel_tol=1e-12)
    # off by default: the constant step size, and no column
    tr = _trainer()
    tr.env_step = 3000
    assert tr.stage2_step_size() == tr.cfg.stage2_lr
    plain = _stage2_log()
    assert "step_size" not in plain or plain["step_size"].isna().all()
    with pytest.raises(ValueError, match="stage2_lr_final"):
        TrainConfig(env_id=ENV, method="goal_only", stage2_lr_final=0.0)
    with pytest.raises(ValueError, match="stage2_lr_final"):
        TrainConfig(env_id=ENV, method="cac", stage2_lr=1e-4, stage2_lr_final=1e-3)


def test_stage2_anneal_gate_holds_the_step_until_training_success_reaches_it():
    """stage2_anneal_gate: stage2_lr until the training success rate first reaches the gate
    (latched: a later drop does not undo it), then linear to stage2_lr_final at the end;
    stage2_anneal_min_steps starts it by that many steps before the end at the latest."""
    from learners.trainer import _COLLISION, _SUCCESS

    def episodes(tr, n_success, n=10):
        tr._episodes.clear()
        tr._episodes.extend([(_SUCCESS, 0, 0, 0, 1)] * n_success
                            + [(_COLLISION, 0, 0, 0, 1)] * (n - n_success))

    kw = dict(stage2_lr=1e-3, stage2_lr_final=0.0, stage2_anneal_gate=0.5)
    tr = _trainer(**kw, stage2_anneal_min_steps=1000)  # steps=4000, Stage 2 from 2000
    tr.env_step = 2200
    episodes(tr, 4)  # 0.4 < 0.5: held
    tr._check_anneal_gate()
    assert math.isnan(tr.anneal_start) and tr.stage2_step_size() == 1e-3
    tr.env_step = 2500
    episodes(tr, 5)  # reaches the gate
    tr._check_anneal_gate()
    assert tr.anneal_start == 2500
    episodes(tr, 0)  # a later drop keeps the anneal going
    for env_step, lr in ((2500, 1e-3), (3250, 5e-4), (4000, 0.0)):
        tr.env_step = env_step
        tr._check_anneal_gate()
        assert tr.anneal_start == 2500
        assert math.isclose(tr.stage2_step_size(), lr, rel_tol=1e-12, abs_tol=1e-18)
    late = _trainer(**kw, stage2_anneal_min_steps=1000)
    episodes(late, 0)
    late.env_step = 2999
    late._check_anneal_gate()
    assert math.isnan(late.anneal_start)
    late.env_step = 3000  # steps - stage2_anneal_min_steps: the deadline
    late._check_anneal_gate()
    assert late.anneal_start == 3000
    never = _trainer(**kw)  # no deadline: a run that never reaches the gate keeps lr
    episodes(never, 1)
    never.env_step = 4000
    never._check_anneal_gate()
    assert math.isnan(never.anneal_start) and never.stage2_step_size() == 1e-3
    for bad in (dict(stage2_anneal_gate=0.5),  # without stage2_lr_final
                dict(stage2_lr_final=0.0, stage2_anneal_gate=0.0),
                dict(stage2_lr_final=0.0, stage2_anneal_gate=1.5),
                dict(stage2_lr_final=0.0, stage2_anneal_gate=True)):
        with pytest.raises(ValueError, match="stage2_anneal_gate"):
            TrainConfig(env_id=ENV, method="cac", **bad)
    for bad in (dict(stage2_lr_final=0.0, stage2_anneal_min_steps=100),  # without a gate
                dict(stage2_lr_final=0.0, stage2_anneal_gate=0.5, stage2_anneal_min_steps=-1),
                dict(stage2_lr_final=0.0, stage2_anneal_gate=0.5, stage2_anneal_min_steps=3000)):
        with pytest.raises(ValueError, match="stage2_anneal_min_steps"):
            TrainConfig(env_id=ENV, method="cac", steps=4000, **bad)


def test_stage2_anneal_gate_in_a_training_run_and_its_checkpoint(tmp_path):
    """A gate the short run never reaches: the logged step size stays stage2_lr until the
    deadline, then falls linearly to 0 at the last step; the start goes to summary.json
    and the checkpoint, and resume restores it."""
    lr0, steps, min_steps = 3e-4, 1600, 400
    kw = dict(env=ENV, method="cac", seed=1, steps=steps, progress=False,
              learning_starts=400, stage2_critic_warmup=10, updates_per_step=1.0,
              stage2_lr=lr0, stage2_lr_final=0.0, stage2_anneal_gate=1.0,
              stage2_anneal_min_steps=min_steps, checkpoint_every=800, **SMALL)
    s = learners.train(out=tmp_path, **kw)
    log = pd.read_csv(tmp_path / "log.csv")
    log = log[(log["stage"] == "stage2") & log["step_dot_g1"].notna()]
    start = s["stage2_anneal_start"]
    assert start == log[log["env_step"] >= steps - min_steps]["env_step"].iloc[0]
    held = log[log["env_step"] < start]
    assert len(held) >= 40 and (held["step_size"] == lr0).all()
    after = log[log["env_step"] >= start]
    np.testing.assert_allclose(after["step_size"],
                               lr0 * (1.0 - (after["env_step"] - start) / (steps - start)),
                               rtol=1e-12, atol=1e-15)
    assert json.loads((tmp_path / "summary.json").read_text())["stage2_anneal_start"] == start
    assert learners.load_checkpoint(tmp_path)["anneal_start"] == start
    cfg = TrainConfig.from_dict(json.loads((tmp_path / "config.json").read_text()))
    t = Trainer(cfg, None, progress=False)
    t.resume(tmp_path / "checkpoint.pt")
    assert t.anneal_start == start


def test_certificate_tail_tracks_the_lowest_values_of_the_batch():
    """cert_tail = q: c_pi folds in (1 - gamma) times the mean of the lowest ceil(q n)
    per-state values, not the batch mean; None keeps the mean."""
    v = torch.tensor([0.9, 0.1, 0.5, 0.3, 0.7, 0.2, 0.8, 0.6, 0.4, 1.0], dtype=torch.float64)
    g = 0.99
    tail = _trainer(cert_tolerance=0.05, cert_tail=0.25, gamma=g)  # ceil(2.5) = 3 values
    assert tail._track_certificate(v) == pytest.approx((1 - g) * (0.1 + 0.2 + 0.3) / 3)
    mean = _trainer(cert_tolerance=0.05, gamma=g)
    assert mean._track_certificate(v) == pytest.approx((1 - g) * v.mean().item())
    tiny = _trainer(cert_tolerance=0.05, cert_tail=0.01, gamma=g)  # at least one value
    assert tiny._track_certificate(v) == pytest.approx((1 - g) * 0.1)


def test_certificate_tail_guard_sees_a_drop_the_mean_hides():
    """The lowest tenth of the batch falls by 0.2 in certificate units, the batch mean by
    0.02: the tail guard (tolerance 0.05) switches to recovery, the mean guard does not."""

    class Dropped(torch.nn.Module):  # the real critic, its lowest-valued states lowered
        def __init__(self, q, drop):
            super().__init__()
            self.q, self.drop = q, drop

        def forward(self, obs, a):
            return self.q(obs, a) - self.drop

    t, rows = None, {}
    for name, kw in {"mean": {}, "tail": {"cert_tail": 0.1}}.items():
        tr = _trainer(cert_tolerance=0.05, cert_ema_updates=1, **kw)
        tr.phase_index = 1
        t = _batch(tr, 64) if t is None else t
        state = tr.gen.get_state()  # the step below draws the same actions
        a, _ = tr.actor.sample(t["obs"], tr._noise(64))
        v = tr.q1(t["obs"], a).min(0).values.to(torch.float64).detach()
        tr.cert_ref = tr._track_certificate(v)  # the statistic before the drop
        drop = torch.zeros(64)
        drop[torch.topk(v, math.ceil(0.1 * 64), largest=False).indices] = 0.2 / (1 - tr.cfg.gamma)
        tr.q1 = Dropped(tr.q1, drop)
        tr.gen.set_state(state)
        rows[name] = tr._stage2_actor(t)
        assert rows[name]["cert_policy"] < tr.cert_ref  # both statistics saw a drop
    assert rows["tail"]["recovery"] == 1
    assert rows["mean"]["recovery"] == 0


def test_certificate_tail_is_validated():
    with pytest.raises(ValueError, match="cert_tail"):
        TrainConfig(env_id=ENV, method="cac", cert_tail=0.1)  # no guard
    for bad in (0.0, 1.0, -0.1, True):
        with pytest.raises(ValueError, match="cert_tail"):
            TrainConfig(env_id=ENV, method="cac", cert_tolerance=0.05, cert_tail=bad)
    ok = TrainConfig(env_id=ENV, method="cac", cert_tolerance=0.05, cert_tail=0.1)
    assert ok.cert_tail == 0.1


def test_cert_recent_computes_the_certificate_on_its_own_minibatch():
    """cert_recent: Stage 2's cert_policy is (1 - gamma) min Q1 on the second minibatch
    ``tc`` with actions from the option's own noise stream, not on the update's batch."""
    tr = _trainer(cert_recent=100, cert_tolerance=0.05, cert_ema_updates=1)
    tr.phase_index = 1
    t, tc = _batch(tr, 64), _batch(tr, 64)
    tc["obs"] = tc["obs"] * 0.5 + 0.3  # other states than t's
    state = tr.cert_gen.get_state()
    with torch.no_grad():
        s, a, _ = tr._cert_sample(tc)
        v = tr.q1(s, a).min(0).values.to(torch.float64).mean().item()
    tr.cert_gen.set_state(state)
    main = tr.gen.get_state()
    row = tr._stage2_actor(t, tc)
    assert row["cert_policy"] == pytest.approx((1 - tr.cfg.gamma) * v)
    assert row["step_dot_g1"] >= -1e-8
    # the update's own stream drew only the task batch's noise
    other = _trainer(cert_recent=100, cert_tolerance=0.05, cert_ema_updates=1)
    other.gen.set_state(main)
    other._noise(64)
    assert torch.equal(other.gen.get_state(), tr.gen.get_state())


def test_cert_recent_leaves_stage1_training_unchanged_and_resumes(tmp_path):
    """Stage 1 trains exactly as without the option (only the logged cert_policy may
    differ); Stage 2 then differs; the option's streams survive a checkpoint."""
    kw = dict(env=ENV, method="cac", seed=1, steps=1600, out=None, progress=False,
              learning_starts=400, stage2_critic_warmup=10, updates_per_step=1.0, **SMALL)
    plain = pd.DataFrame(learners.train(**kw)["log"])
    recent = pd.DataFrame(learners.train(**kw, cert_recent=200)["log"])
    cols = [c for c in plain.columns if c != "cert_policy"]
    s1p, s1r = plain[plain["stage"] == "stage1"], recent[recent["stage"] == "stage1"]
    pd.testing.assert_frame_equal(s1p[cols].reset_index(drop=True),
                                  s1r[cols].reset_index(drop=True))
    assert not np.allclose(s1p["cert_policy"], s1r["cert_policy"])
    s2p, s2r = (x[(x["stage"] == "stage2") & x["step_dot_g1"].notna()] for x in (plain, recent))
    assert len(s2p) == len(s2r) > 0 and not np.allclose(s2p["actor_loss"], s2r["actor_loss"])
    assert (s2r["step_dot_g1"] >= -1e-8).all()
    from learners.checkpoint import save_checkpoint

    tr = _trainer(cert_recent=200)
    tr.cert_rng.integers(0, 10, size=5)  # move the streams off their seeds
    torch.randn(3, generator=tr.cert_gen)
    save_checkpoint(tr, tmp_path / "checkpoint.pt", replay=True)
    fresh = _trainer(cert_recent=200)
    fresh.resume(tmp_path / "checkpoint.pt")
    assert torch.equal(fresh.cert_gen.get_state(), tr.cert_gen.get_state())
    assert fresh.cert_rng.integers(0, 10**9) == tr.cert_rng.integers(0, 10**9)


def test_cert_recent_is_validated():
    for bad in (0, -5, 2.5, True):
        with pytest.raises(ValueError, match="cert_recent"):
            TrainConfig(env_id=ENV, method="cac", cert_recent=bad)
    with pytest.raises(ValueError, match="cert_recent"):
        TrainConfig(env_id=ENV, method="goal_only", cert_recent=100)
    assert TrainConfig(env_id=ENV, method="unrestricted", cert_recent=100).cert_recent == 100


def test_recovery_step_stage1_takes_stage1s_update_on_the_certificate_batch():
    """recovery_step = "stage1": in recovery the actor moves by Stage 1's Adam step on
    alpha log pi - min Q1 (the same step a Stage-1 update on that batch takes), and the
    log marks it recovery; out of recovery the step is Eq. (3)'s as before."""
    import copy

    tr = _trainer(cert_tolerance=0.05, cert_ema_updates=1, recovery_step="stage1")
    tr.phase_index = 1
    t = _batch(tr, 64)
    tr.cert_ref = 10.0  # far above any certificate: recovery
    ref = copy.deepcopy(tr)  # the same networks, optimiser state and generators
    ref.phase_index = 0
    row = tr._stage2_actor(t)
    assert row["recovery"] == 1 and row["restricted_status"] == "recovery"
    ref._adam_actor(t)  # Stage 1's update, drawing the same noise
    for p, q in zip(tr.actor.parameters(), ref.actor.parameters(), strict=True):
        assert torch.allclose(p, q, atol=1e-7)
    tr.cert_ref = -10.0  # below any certificate: Eq. (3)
    row = tr._stage2_actor(t)
    assert row["recovery"] == 0 and row["step_dot_g1"] >= -1e-8
    with pytest.raises(ValueError, match="recovery_step"):
        TrainConfig(env_id=ENV, method="cac", recovery_step="stage1")  # no guard
    with pytest.raises(ValueError, match="recovery_step"):
        TrainConfig(env_id=ENV, method="cac", cert_tolerance=0.05, recovery_step="adam")


def test_recovery_step_j1_entropy_is_the_j1_step_with_stage1s_entropy_term():
    """recovery_step = "j1_entropy": the J1 recovery step (same metric, same length) along
    the gradient of J1 + alpha H. With the temperature near zero it is the J1 step; with a
    large one it raises the batch's entropy, which the J1 step (no entropy term) lowers."""
    import copy

    def recovery_move(recovery_step, log_alpha):
        tr = _trainer(cert_tolerance=0.05, cert_ema_updates=1, recovery_step=recovery_step,
                      stage2_lr=1e-3)
        tr.phase_index = 1
        with torch.no_grad():
            tr.log_alpha.fill_(log_alpha)
        t = _batch(tr, 64)
        tr.cert_ref = 10.0  # far above any certificate: recovery
        before = copy.deepcopy(tr.actor)
        row = tr._stage2_actor(t)
        assert row["recovery"] == 1 and row["restricted_status"] == "recovery"
        noise = torch.randn(64, tr.act_dim, generator=torch.Generator().manual_seed(3),
                            dtype=torch.float64)
        with torch.no_grad():
            h = [-net.sample(t["obs"], noise)[1].mean().item() for net in (before, tr.actor)]
        delta = (parameters_to_vector(tr.actor.parameters())
                 - parameters_to_vector(before.parameters())).detach()
        return delta, h[1] - h[0]

    d_j1, _ = recovery_move("j1", -30.0)
    d_soft, _ = recovery_move("j1_entropy", -30.0)
    assert d_soft.norm() > 0 and torch.allclose(d_soft, d_j1, rtol=1e-5, atol=1e-9)
    _, dh_j1 = recovery_move("j1", 5.0)
    d_soft, dh_soft = recovery_move("j1_entropy", 5.0)
    assert not torch.allclose(d_soft, d_j1) and dh_soft > 0 and dh_soft > dh_j1
    with pytest.raises(ValueError, match="recovery_step"):
        TrainConfig(env_id=ENV, method="cac", recovery_step="j1_entropy")  # no guard


def test_recovery_step_stage1_trains_with_cert_recent(monkeypatch):
    """A whole short training in which every Stage-2 update is a Stage-1 recovery step
    (the tracked certificate is forced below any floor)."""
    cfg = TrainConfig(env_id=ENV, method="cac", seed=1, steps=1600, learning_starts=400,
                      stage2_critic_warmup=10, updates_per_step=1.0, cert_tolerance=0.05,
                      recovery_step="stage1", cert_recent=200, **SMALL)
    tr = Trainer(cfg, None, progress=False)
    real = tr._track_certificate
    monkeypatch.setattr(tr, "_track_certificate",
                        lambda v: real(v) if tr.phase == "stage1" else -1.0)
    tr.train()
    log = pd.DataFrame(tr.log_rows)
    s2 = log[(log["stage"] == "stage2") & log["step_dot_g1"].notna()]
    assert len(s2) > 0 and (s2["recovery"] == 1).all()
    assert set(s2["restricted_status"]) == {"recovery"}
    assert all(torch.isfinite(p).all() for p in tr.actor.parameters())


def test_stage1_gate_extends_stage1_until_the_window_success_reaches_it():
    """stage1_gate: past Stage 1's planned end, one more batched step while the success
    rate of the episodes that ended in the last stage1_gate_window env steps is below the
    gate (or no episode ended there), up to stage1_gate_max_steps; Stage 2's length, the
    anneal and the run's end move with the extension."""
    tr = _trainer(stage1_gate=0.5, stage1_gate_window=1000, stage1_gate_max_steps=64,
                  stage2_lr=1e-3, stage2_lr_final=0.0)  # steps=4000, Stage 2 from 2000
    assert tr.phase == "stage1" and math.isnan(tr.stage1_gate_rate())
    tr.env_step = 2000
    assert tr._extend_stage1() and tr.stage1_extra == 8  # no episode in the window
    tr._gate_episodes.extend([(500, 1)] * 9 + [(1200, 1), (1500, 0), (1900, 0)])
    assert tr.stage1_gate_rate() == pytest.approx(1 / 3)  # the nine at 500 fell out
    assert len(tr._gate_episodes) == 3
    assert tr._extend_stage1() and tr.stage1_extra == 16
    tr._gate_episodes.append((2010, 1))  # 2 of 4: the gate is reached
    assert not tr._extend_stage1() and tr.stage1_extra == 16
    tr._gate_episodes.append((2020, 0))  # 2 of 5, below again, but the cap binds
    tr.stage1_extra = 64
    assert not tr._extend_stage1()
    assert tr.total_steps == 4064 and tr.stage2_begin() == 2064
    tr.phase_index, tr.env_step = 1, 3064  # half of the moved Stage 2
    assert tr.stage2_step_size() == pytest.approx(5e-4)
    assert not tr._extend_stage1()  # Stage 2 never extends


def test_stage1_gate_run_trains_its_stage2_after_the_extension(tmp_path):
    """A gate no run can reach: Stage 1 runs its planned 800 env steps plus the cap, Stage 2
    its planned 800; the first 800 steps are those of the same run without a gate (Stage 1
    does not read the gate before its planned end); the end of Stage 1 is exported, in
    summary.json, and what studies.select and learners.averaging read as the boundary."""
    from controllers.policy import load_policy
    from learners.averaging import run_stages
    from studies.select import stage1_steps

    kw = dict(env=ENV, method="cac", seed=3, steps=1600, progress=False, learning_starts=400,
              stage2_critic_warmup=10, updates_per_step=0.5, **SMALL)
    gated = learners.train(out=tmp_path, stage1_gate=1.0, stage1_gate_max_steps=240,
                           stage1_gate_window=400, **kw)
    assert gated["env_steps"] == 1840 and gated["stage1_env_steps"] == 1040
    assert 0.0 <= gated["stage1_gate_rate"] < 1.0 or math.isnan(gated["stage1_gate_rate"])
    log = pd.read_csv(tmp_path / "log.csv")
    s1, s2 = log[log.stage == "stage1"], log[log.stage == "stage2"]
    # Stage 2's critic warm-up updates log at its first env step, 1040
    assert s1.env_step.max() <= 1040 == s2.env_step.min() and s2.env_step.max() > 1800
    assert load_policy(tmp_path / "policy_stage1.npz")[1]["env_steps"] == 1040
    assert run_stages(tmp_path) == (1040, 1840) and stage1_steps(tmp_path) == 1040
    plain = pd.DataFrame(learners.train(out=None, **kw)["log"])
    cols = ["update", "env_step", "q1_loss", "actor_loss", "alpha", "success_rate"]

    def first(d):  # the rows of the planned Stage 1
        return d[(d.stage == "stage1") & (d.env_step <= 800)][cols].reset_index(drop=True)

    assert len(first(log)) > 10
    pd.testing.assert_frame_equal(first(log), first(plain), check_dtype=False)


def test_stage1_gate_state_survives_a_checkpoint_and_is_validated(tmp_path):
    from learners.checkpoint import save_checkpoint

    kw = dict(stage1_gate=0.1, stage1_gate_max_steps=400, stage1_gate_window=500)
    tr = _trainer(**kw)
    tr.env_step, tr.stage1_extra, tr.stage1_end_rate = 2100, 100, 0.05
    tr._gate_episodes.extend([(1700, 0), (2050, 1)])
    save_checkpoint(tr, tmp_path / "checkpoint.pt", replay=True)
    fresh = _trainer(**kw)
    fresh.resume(tmp_path / "checkpoint.pt")
    assert (fresh.env_step, fresh.stage1_extra, fresh.stage1_end_rate) == (2100, 100, 0.05)
    assert list(fresh._gate_episodes) == [(1700, 0), (2050, 1)]
    for bad in (dict(method="safety_only", stage1_gate=0.1, stage1_gate_max_steps=10),
                dict(method="balanced", stage1_gate=0.1, stage1_gate_max_steps=10),
                dict(stage1_gate=0.0, stage1_gate_max_steps=10),
                dict(stage1_gate=1.5, stage1_gate_max_steps=10),
                dict(stage1_gate=True, stage1_gate_max_steps=10),
                dict(stage1_gate=0.1),  # no room to extend
                dict(stage1_gate=0.1, stage1_gate_max_steps=10, stage1_gate_window=0)):
        with pytest.raises(ValueError, match="stage1_gate"):
            TrainConfig(env_id=ENV, **{"method": "cac", **bad})
    with pytest.raises(ValueError, match="stage1_gate_max_steps"):
        TrainConfig(env_id=ENV, method="cac", stage1_gate_max_steps=10)


_PAUSE = dict(env=ENV, method="cac", progress=False, learning_starts=160, updates_per_step=0.5,
              stage2_critic_warmup=20, steps=1600, **SMALL)  # Stage 1 ends at 800 env steps


def test_stop_at_pauses_at_stage2_start_and_resumes(tmp_path):
    full, paused = tmp_path / "full", tmp_path / "paused"
    learners.train(out=full, seed=3, **_PAUSE)
    s = learners.train(out=paused, seed=3, stop_at=800, **_PAUSE)
    assert s["stopped_at"] == s["env_steps"] == 800 and (paused / "replay.npz").is_file()
    st = learners.load_checkpoint(paused)
    assert st["env_step"] == 800 and not st["stage2_warm"]  # before Stage 2's critic warm-up
    stage1 = pd.read_csv(paused / "log.csv")
    assert set(stage1["stage"]) == {"stage1"}
    ref = pd.read_csv(full / "log.csv")
    pd.testing.assert_frame_equal(stage1, ref.iloc[: len(stage1)],  # pausing changes nothing
                                  check_dtype=False)
    s = learners.train(out=paused, seed=3, resume=True, **_PAUSE)
    log = pd.read_csv(paused / "log.csv")
    assert s["env_steps"] == 1600 and "stopped_at" not in s
    assert (np.diff(log["update"]) == 1).all() and log["update"].iloc[-1] == s["updates"]
    # Stage 2's critic warm-up runs once, on the restored state, as in the uninterrupted run
    warm = lambda d: d[(d["stage"] == "stage2") & d["actor_loss"].isna()]  # noqa: E731
    pd.testing.assert_frame_equal(warm(log).reset_index(drop=True),
                                  warm(ref).reset_index(drop=True))
    # the final checkpoint carries no replay data, so the paused run's replay.npz is gone
    assert not (paused / "replay.npz").exists()


def test_stop_at_is_validated(tmp_path):
    with pytest.raises(ValueError, match="before its end"):
        learners.train(out=tmp_path, seed=3, stop_at=1600, **_PAUSE)
    with pytest.raises(ValueError, match="run directory"):
        learners.train(out=None, seed=3, stop_at=800, **_PAUSE)
    from learners.training import main

    with pytest.raises(SystemExit, match="--stop-at"):
        main(["--out", str(tmp_path / "cli"), "--steps", "1600", "--stop-at", "0",
              "--no-progress"])


def _paused(path, seed, **kw):
    learners.train(out=path, seed=seed, stop_at=800, **{**_PAUSE, **kw})
    return path


def test_graft_swaps_the_safety_critic_only_and_resumes(tmp_path):
    from learners.graft import PARTS, main

    a, b = _paused(tmp_path / "a", 3), _paused(tmp_path / "b", 4)
    out = main(["--base", str(a), "--donor", str(b), "--out", str(tmp_path / "a_b")])
    g, sa, sb = (learners.load_checkpoint(p) for p in (out, a, b))
    same = lambda x, y: all(torch.equal(x[k], y[k]) for k in x)  # noqa: E731
    for key in PARTS["safety_critic"][:2]:
        assert same(g[key], sb[key]) and not same(g[key], sa[key])
    for key in ("actor", "q2", "q2_targ"):
        assert same(g[key], sa[key])
    assert torch.equal(g["torch_generator"], sa["torch_generator"])
    assert json.loads((out / "graft.json").read_text())["donor_seed"] == 4
    control = main(["--base", str(a), "--donor", str(a), "--out", str(tmp_path / "a_a")])
    assert json.loads((control / "graft.json").read_text())["grafted"] == []
    runs = {}
    for name, path in (("graft", out), ("control", control)):
        learners.train(out=path, seed=3, resume=True, **_PAUSE)
        runs[name] = pd.read_csv(path / "log.csv")
    n = len(pd.read_csv(a / "log.csv"))
    pd.testing.assert_frame_equal(runs["graft"].iloc[:n], runs["control"].iloc[:n])
    # the first Stage-2 critic update sees one minibatch in both, through different critics
    assert runs["graft"]["q1_loss"].iloc[n] != runs["control"]["q1_loss"].iloc[n]
    assert runs["graft"]["q2_loss"].iloc[n] == runs["control"]["q2_loss"].iloc[n]


def test_graft_refuses_what_it_cannot_pair(tmp_path):
    from learners.graft import graft

    a, b = _paused(tmp_path / "a", 3), _paused(tmp_path / "b", 4)
    other = _paused(tmp_path / "tau", 4, tau=0.01)
    with pytest.raises(ValueError, match="differ in tau"):
        graft(a, other, tmp_path / "x")
    later = tmp_path / "later"
    learners.train(out=later, seed=4, stop_at=960, **_PAUSE)
    with pytest.raises(ValueError, match="same step"):
        graft(a, later, tmp_path / "y")
    guarded = [_paused(tmp_path / f"g{s}", s, cert_tolerance=0.05) for s in (3, 4)]
    with pytest.raises(ValueError, match="cert_tolerance"):
        graft(*guarded, tmp_path / "z")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("x")
    with pytest.raises(FileExistsError, match="not empty"):
        graft(a, b, tmp_path / "full")
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        graft(tmp_path / "nowhere", b, tmp_path / "w")
    with pytest.raises(ValueError, match="part must be one or more of"):
        graft(a, b, tmp_path / "v", part="replay")


def test_graft_of_the_actor_keeps_the_critics(tmp_path):
    from learners.graft import graft

    a, b = _paused(tmp_path / "a", 3), _paused(tmp_path / "b", 4)
    out = graft(a, b, tmp_path / "a_actor_b", part="actor")
    g, sa, sb = (learners.load_checkpoint(p) for p in (out, a, b))
    same = lambda x, y: all(torch.equal(x[k], y[k]) for k in x)  # noqa: E731
    assert same(g["actor"], sb["actor"]) and not same(g["actor"], sa["actor"])
    assert torch.equal(g["log_alpha"], sb["log_alpha"])
    for key in ("q1", "q1_targ", "q2"):
        assert same(g[key], sa[key])
    assert json.loads((out / "graft.json").read_text())["parts"] == ["actor"]
    s = learners.train(out=out, seed=3, resume=True, **_PAUSE)
    assert s["env_steps"] == 1600


def test_graft_of_the_task_critic_and_the_random_streams(tmp_path):
    from learners.graft import graft

    a, b = _paused(tmp_path / "a", 3), _paused(tmp_path / "b", 4)
    out = graft(a, b, tmp_path / "a_q2rng_b", part="task_critic, rng")
    g, sa, sb = (learners.load_checkpoint(p) for p in (out, a, b))
    same = lambda x, y: all(torch.equal(x[k], y[k]) for k in x)  # noqa: E731
    for key in ("q2", "q2_targ"):
        assert same(g[key], sb[key]) and not same(g[key], sa[key])
    for key in ("actor", "q1", "q1_targ"):
        assert same(g[key], sa[key])
    assert torch.equal(g["torch_generator"], sb["torch_generator"])
    assert g["numpy_generator"] == sb["numpy_generator"] != sa["numpy_generator"]
    assert json.loads((out / "graft.json").read_text())["parts"] == ["task_critic", "rng"]
    assert learners.train(out=out, seed=3, resume=True, **_PAUSE)["env_steps"] == 1600


def test_stage2_demos_add_filter_episodes_where_stage2_starts(tmp_path):
    import shutil

    import gymnasium as gym

    import controllers

    base, demo = _paused(tmp_path / "base", 5), tmp_path / "demo"
    shutil.copytree(base, demo)
    # a Stage-2-start checkpoint resumes with demos; one batched Stage-2 step, then pause
    s = learners.train(out=demo, seed=5, resume=True, stop_at=808, stage2_demos=2, **_PAUSE)
    assert s["demo_episodes"] == 2 and s["demo_env_steps"] > 0 and s["demo_s"] > 0
    assert 0 <= s["demo_goals"] + s["demo_collisions"] <= 2
    st = learners.load_checkpoint(demo)
    assert st["replay_size"] == 808 + s["demo_env_steps"]  # env_step does not count them
    assert st["demo_stats"]["demo_episodes"] == 2
    rep = np.load(demo / "replay.npz")
    rows = slice(800, 800 + s["demo_env_steps"])
    ends = rep["goal"][rows] | rep["collision"][rows]
    assert ends.sum() == s["demo_goals"] + s["demo_collisions"]
    assert np.abs(rep["action"][rows]).max() <= 1.0
    # the demos are the filter's episodes: the first one's first step
    env = gym.make(ENV)
    from learners.trainer import _DEMO_STREAM

    seed = int(np.random.SeedSequence([5, _DEMO_STREAM, 0]).generate_state(1)[0])
    obs, info = env.reset(seed=seed)
    ctrl = controllers.make("cbf_qp", env)
    ctrl.reset(seed=seed)
    np.testing.assert_allclose(rep["obs"][800], obs, rtol=1e-6)
    np.testing.assert_allclose(rep["action"][800], np.clip(ctrl.act(obs, info), -1, 1),
                               rtol=1e-6)
    # Stage 1's log is untouched; the warm-up now sees the demos, so Stage 2 differs
    ref = pd.read_csv(base / "log.csv")
    log = pd.read_csv(demo / "log.csv")
    pd.testing.assert_frame_equal(log.iloc[: len(ref)], ref, check_dtype=False)
    s_ref = learners.train(out=base, seed=5, resume=True, stop_at=808, **_PAUSE)
    assert "demo_episodes" not in s_ref
    warm = pd.read_csv(base / "log.csv").iloc[len(ref):]
    assert not np.allclose(warm["q2_loss"].to_numpy(float),
                           log.iloc[len(ref):]["q2_loss"].to_numpy(float))
    # past the warm-up the option is part of the run and can no longer change
    with pytest.raises(ValueError, match="same configuration"):
        learners.train(out=demo, seed=5, resume=True, stage2_demos=3, **_PAUSE)


def test_stage2_demos_draw_no_random_numbers_and_are_validated():
    tr = _trainer(stage2_demos=1)
    g, r = tr.gen.get_state().clone(), json.dumps(tr.rng.bit_generator.state)
    tr.collect_demos()
    assert tr.demo_stats["demo_episodes"] == 1 and tr.buffer.size == tr.demo_stats["demo_env_steps"]
    assert torch.equal(tr.gen.get_state(), g) and json.dumps(tr.rng.bit_generator.state) == r
    for bad in (-1, True, 1.5):
        with pytest.raises(ValueError, match="stage2_demos"):
            TrainConfig(env_id=ENV, method="cac", stage2_demos=bad)
    for method in ("goal_only", "balanced", "safety_only"):
        with pytest.raises(ValueError, match="two-stage"):
            TrainConfig(env_id=ENV, method=method, stage2_demos=2)
