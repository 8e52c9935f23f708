"""studies.seeds: per-run rates, target counts over runs, the two-level bootstrap, errors."""

import re

import numpy as np
import pandas as pd
import pytest

from studies.seeds import (
    SeedsError,
    Targets,
    load_runs,
    main,
    run_table,
    summarize_runs,
    two_level_bootstrap,
)


def _study(path, runs: dict[str, tuple[int, int, int]], seeds=None, env="safenav/AUV2D-v0"):
    """Write an episodes.csv with, per variant, (successes, collisions, timeouts)."""
    rows = []
    for variant, counts in runs.items():
        outcomes = [o for o, k in zip(("success", "collision", "timeout"), counts, strict=True)
                    for _ in range(k)]
        s = seeds if seeds is not None else range(1_000_000, 1_000_000 + len(outcomes))
        rows += [{"env": env, "method": "cac", "variant": variant, "seed": sd, "outcome": o}
                 for sd, o in zip(s, outcomes, strict=True)]
    path.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(path / "episodes.csv", index=False)
    return path


def test_runs_rates_and_target_counts(tmp_path):
    a = _study(tmp_path / "a", {"seed 1": (95, 3, 2), "seed 2": (80, 10, 10),
                                "seed 1, averaged": (50, 50, 0)})
    b = _study(tmp_path / "b", {"seed 3": (91, 5, 4)})
    runs = load_runs([a, b])
    assert sorted(set(runs["run"])) == ["a/seed 1", "a/seed 2", "b/seed 3"]  # not "averaged"
    targets = Targets(success=0.9, collision=0.05)
    table = run_table(runs, targets).set_index("run")
    assert table.loc["a/seed 1", "success"] == 0.95
    assert table.loc["a/seed 2", "collision"] == 0.10
    assert table["meets_both"].to_dict() == {"a/seed 1": True, "a/seed 2": False,
                                             "b/seed 3": True}  # 5% meets "<= 5%"
    assert table.loc["a/seed 2", "success_lo"] < 0.8 < table.loc["a/seed 2", "success_hi"]
    summaries = summarize_runs(table.reset_index(), n_boot=500)
    assert summaries["study"].tolist() == ["a", "b", "all"]
    assert summaries["runs"].tolist() == [2, 1, 3]
    assert summaries["meets_both"].tolist() == [1, 1, 2]
    summary = summaries.iloc[2]
    assert (summary["meets_success"], summary["meets_collision"], summary["meets_both"]) == (
        2, 2, 2)
    assert summary["mean_success"] == pytest.approx((0.95 + 0.80 + 0.91) / 3)
    assert summary["worst_success"] == 0.80 and summary["worst_collision"] == 0.10
    assert summary["mean_success_lo"] <= summary["mean_success"] <= summary["mean_success_hi"]


def test_bootstrap_resamples_runs_not_only_episodes():
    """Two runs at 0% and 100% of many episodes: an episode-only bootstrap would give a
    narrow interval around 50%, resampling the runs spreads it to nearly [0, 1]."""
    counts = np.array([[0, 1000, 0], [1000, 0, 0]])
    lo, hi = two_level_bootstrap(counts, np.random.default_rng(0), n_boot=4000)
    assert lo[0] == 0.0 and hi[0] == 1.0
    same = np.array([[500, 500, 0]] * 6)
    lo, hi = two_level_bootstrap(same, np.random.default_rng(0), n_boot=4000)
    # Identical runs: only the episode noise remains, ~ +-1.96 sqrt(.25 / 3000) = +-1.8%.
    assert 0.47 < lo[0] < 0.5 < hi[0] < 0.53


def test_bootstrap_is_seeded():
    counts = np.array([[90, 5, 5], [70, 20, 10], [95, 4, 1]])
    a = two_level_bootstrap(counts, np.random.default_rng(3), n_boot=300)
    b = two_level_bootstrap(counts, np.random.default_rng(3), n_boot=300)
    np.testing.assert_array_equal(a, b)


def test_main_writes_tables(tmp_path, capsys):
    a = _study(tmp_path / "a", {"seed 1": (95, 3, 2), "seed 2": (80, 10, 10)})
    table, summary = main([str(a), "--success-target", "0.9", "--collision-target", "0.05",
                           "--boot", "200", "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert "| a/seed 1 | 100 | 95.0 [" in out and "| 1 / 2 [" in out
    assert len(pd.read_csv(tmp_path / "out" / "seeds.csv")) == 2
    assert pd.read_csv(tmp_path / "out" / "summary.csv")["meets_both"].tolist() == [1]
    assert (tmp_path / "out" / "seeds.md").read_text() in out


def test_different_scenes_are_refused(tmp_path):
    a = _study(tmp_path / "a", {"seed 1": (5, 0, 0)}, seeds=range(5))
    b = _study(tmp_path / "b", {"seed 2": (5, 0, 0)}, seeds=range(1, 6))
    with pytest.raises(SeedsError, match="other scenes"):
        load_runs([a, b])


def test_no_matching_variant_names_the_variants(tmp_path):
    a = _study(tmp_path / "a", {"final": (5, 0, 0)})
    with pytest.raises(SeedsError, match=r"no variant .*its variants: \['final'\]"):
        load_runs([a])


@pytest.mark.parametrize("argv, match", [
    (["{missing}"], "does not exist"),
    (["{a}", "--variant", "("], "not a regular expression"),
])
def test_bad_input_exits_with_the_fix(tmp_path, argv, match):
    a = _study(tmp_path / "a", {"seed 1": (5, 0, 0)})
    argv = [x.format(missing=tmp_path / "nope", a=a) for x in argv]
    with pytest.raises(SystemExit, match=match):
        main(argv)


@pytest.mark.parametrize("flag, value, match", [
    ("--success-target", "90", r"give it in \[0, 1\]"),
    ("--collision-target", "x", "is not a number"),
])
def test_bad_targets_are_refused(tmp_path, capsys, flag, value, match):
    a = _study(tmp_path / "a", {"seed 1": (5, 0, 0)})
    with pytest.raises(SystemExit):
        main([str(a), flag, value])
    assert re.search(match, capsys.readouterr().err)
