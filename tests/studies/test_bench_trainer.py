"""studies.bench_trainer: its update-count model and a tiny run of the benchmark."""

import json
from pathlib import Path

import pytest

from studies.bench_trainer import load_config, main, updates_per_phase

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
