"""studies.seeds: per-run rates, target counts over runs, the two-level bootstrap, errors."""

import json
import re

import numpy as np
import pandas as pd
import pytest

from studies.seeds import (
    SeedsError,
    Targets,
    compare_studies,
    load_runs,
    main,
    run_table,
    summarize_runs,
    two_level_bootstrap,
)
from studies.stats import runs_for_power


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


def test_compare_studies_against_the_first(tmp_path):
    """Five failing reference runs against five that meet both targets: the difference of
    the means has an interval away from 0, and Fisher's exact test gives 2/252."""
    a = _study(tmp_path / "a", {f"seed {i}": (60 + i, 30 - i, 10) for i in range(5)})
    b = _study(tmp_path / "b", {f"seed {i}": (95, 2 + i % 2, 3 - i % 2) for i in range(5)})
    table = run_table(load_runs([a, b]), Targets(success=0.9, collision=0.05))
    cmp = compare_studies(table, n_boot=500)
    assert len(cmp) == 1
    r = cmp.iloc[0]
    assert (r["study"], r["reference"], r["runs"], r["reference_runs"]) == ("b", "a", 5, 5)
    ref = table[table["study"] == "a"]
    other = table[table["study"] == "b"]
    assert r["diff_collision"] == pytest.approx(other["collision"].mean() - ref["collision"].mean())
    assert r["diff_collision_hi"] < 0 < r["diff_success_lo"]
    assert r["diff_collision_lo"] <= r["diff_collision"] <= r["diff_collision_hi"]
    assert (r["meets_both"], r["meets_both_reference"]) == (5, 0)
    assert r["meets_both_p"] == pytest.approx(2 / 252)
    assert r["meets_both_runs_80"] == runs_for_power(1.0, 0.0) == 4
    # Identical recipes: p = 1 and an interval around 0.
    a2 = _study(tmp_path / "a2", {f"seed {i}": (60 + i, 30 - i, 10) for i in range(5)})
    same = compare_studies(run_table(load_runs([a, a2]), Targets(0.9, 0.05)), n_boot=500)
    assert same.iloc[0]["meets_both_p"] == 1.0
    assert np.isnan(same.iloc[0]["meets_both_runs_80"])  # equal counts: no size suffices
    assert same.iloc[0]["diff_success_lo"] < 0 < same.iloc[0]["diff_success_hi"]
    # One recipe: nothing to compare.
    assert compare_studies(run_table(load_runs([a])), n_boot=100).empty


def test_main_writes_the_comparison_with_two_studies(tmp_path, capsys):
    a = _study(tmp_path / "a", {"seed 1": (80, 15, 5), "seed 2": (90, 4, 6)})
    b = _study(tmp_path / "b", {"seed 3": (96, 2, 2)})
    out = tmp_path / "out"
    main([str(a), str(b), "--success-target", "0.9", "--collision-target", "0.05",
          "--boot", "200", "--out", str(out)])
    text = capsys.readouterr().out
    assert "| b | a | 1 vs 2 |" in text
    assert f"1 / 1 vs 1 / 2 (p = 1.00; 80% power at {runs_for_power(1.0, 0.5)} runs each)" in text
    cmp = pd.read_csv(out / "compare.csv")
    assert cmp["study"].tolist() == ["b"] and cmp["reference"].tolist() == ["a"]
    main([str(a), "--boot", "200", "--out", str(tmp_path / "one")])
    assert not (tmp_path / "one" / "compare.csv").exists()


def _train_summaries(study, success: dict[str, float], env="AUV2D-v0"):
    """The summary.json that --train-missing writes beside each run's policy."""
    for variant, rate in success.items():
        d = study / "policies" / env / variant / "cac"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({"success_rate": rate, "episodes": 4000}))


def test_selection_by_training_success(tmp_path, capsys):
    a = _study(tmp_path / "a", {"seed 1": (95, 3, 2), "seed 2": (40, 4, 56),
                                "seed 3": (92, 4, 4)})
    _train_summaries(a, {"seed 1": 0.9, "seed 2": 0.5, "seed 3": 0.75})
    table, summary = main([str(a), "--success-target", "0.9", "--collision-target", "0.05",
                           "--min-train-success", "0.75", "--boot", "200"])
    assert table.set_index("run")["accepted"].to_dict() == {
        "a/seed 1": True, "a/seed 2": False, "a/seed 3": True}  # 0.75 meets ">= 0.75"
    rows = summary.set_index("study")
    assert rows.loc["a", "runs"] == 3 and rows.loc["a", "meets_both"] == 2
    kept = rows.loc["a, train success >= 0.75"]
    assert kept["runs"] == 2 and kept["meets_both"] == 2
    assert kept["mean_success"] == pytest.approx((0.95 + 0.92) / 2)
    out = capsys.readouterr().out
    assert "| a/seed 2 | 100 | 40.0 [" in out and "| 0.50 | no |" in out
    assert "| a, train success >= 0.75 | 2 |" in out


def test_selection_without_training_summaries_says_what_to_do(tmp_path):
    a = _study(tmp_path / "a", {"seed 1": (5, 0, 0)})
    with pytest.raises(SystemExit, match=r"summary\.json does not exist.*--train-missing"):
        main([str(a), "--min-train-success", "0.75"])
    (a / "policies" / "AUV2D-v0" / "seed 1" / "cac").mkdir(parents=True)
    (a / "policies" / "AUV2D-v0" / "seed 1" / "cac" / "summary.json").write_text("{}")
    with pytest.raises(SystemExit, match="no training success_rate"):
        main([str(a), "--min-train-success", "0.75"])
