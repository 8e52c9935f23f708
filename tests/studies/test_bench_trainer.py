"""studies.bench_trainer: its update-count model and a tiny run of the benchmark."""

import json
from pathlib import Path

import pytest

from studies.bench_trainer import load_config, main, updates_per_phase, with_overrides

PRETRAINED = Path(__file__).resolve().parents[2] / "learners" / "pretrained"


@pytest.mark.parametrize(
    "run",
    sorted(p.parent for p in PRETRAINED.glob("*/*/summary.json")),
    ids=lambda p: f"{p.parent.name}/{p.name}",
)
def test_update_count_matches_the_shipped_runs(run):
    """The projected update count is the trainer's: every shipped run's summary agrees."""
    counts = updates_per_phase(load_config(str(run), "unused"))
    assert sum(counts.values()) == json.loads((run / "summary.json").read_text())["updates"]


def test_tiny_benchmark_prints_every_phase(capsys):
    main(["--env", "safenav/Nav2D-v0", "--updates", "2", "--fill", "300"])
    out = capsys.readouterr().out
    for name in ("S1 critics", "stage 1", "S2 critics", "stage 2", "min of updates"):
        assert name in out


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--updates", "0"], "at least 1"),
        (["--run", "/nonexistent"], "no config.json"),
        (["--env", "safenav/Nav2D-v0", "--fill", "10"], "at least the batch size"),
    ],
)
def test_bad_arguments_are_refused(argv, match):
    with pytest.raises(SystemExit, match=match):
        main(argv)


def test_override_benchmarks_both_configurations(capsys):
    main(["--env", "safenav/Nav2D-v0", "--updates", "2", "--fill", "300",
          "--set", "critic_hidden=[32, 32]", "--set", "batch_size=64"])
    out = capsys.readouterr().out
    assert "critics [256, 256, 256]" in out and "critics [32, 32]" in out
    assert "batch 64" in out
    assert "x the first configuration's update time" in out


def test_overrides_are_parsed_as_json():
    cfg = with_overrides(load_config(None, "safenav/Nav2D-v0"),
                         ["critic_hidden=[64,64]", "torch_threads=2", "task_reward=dense"])
    assert cfg.critic_hidden == (64, 64) and cfg.torch_threads == 2
    assert cfg.task_reward == "dense"


@pytest.mark.parametrize(
    ("sets", "match"),
    [(["critic_hidden"], "FIELD=VALUE"), (["no_such_field=1"], "no_such_field"),
     (["batch_size=0"], "batch_size")],
)
def test_bad_overrides_are_refused(sets, match):
    with pytest.raises(SystemExit, match=match):
        with_overrides(load_config(None, "safenav/Nav2D-v0"), sets)
