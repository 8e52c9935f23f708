"""studies.paired: two methods of a study compared scene by scene."""

from __future__ import annotations

import pandas as pd
import pytest
from scipy.stats import binomtest

from studies import paired

ENV = "safenav/AUV2D-v0"


def _write(tmp_path, outcomes: dict[tuple[str, str], list[str]]):
    rows = []
    for (method, variant), outs in outcomes.items():
        rows += [{"env": ENV, "method": method, "variant": variant, "seed": 100 + i,
                  "repeat": 0, "outcome": o} for i, o in enumerate(outs)]
    pd.DataFrame(rows).to_csv(tmp_path / "episodes.csv", index=False)
    return tmp_path


S, C, T = "success", "collision", "timeout"


def test_discordant_scenes_and_mcnemar(tmp_path):
    d = _write(tmp_path, {
        ("cac", "seed 1"): [S, C, C, C, T, S, S, S],
        ("cac+cert", "seed 1"): [S, S, T, C, S, C, S, S],
        ("cac", "seed 2"): [S, S, S, S],
        ("cac+cert", "seed 2"): [S, S, S, S],
    })
    pairs = paired.load_pairs(d, "cac", "cac+cert")
    table = paired.pair_table(pairs).set_index("variant")
    r = table.loc["seed 1"]
    assert r["n"] == 8
    assert r["base_collision"] == 3 / 8 and r["other_collision"] == 2 / 8
    # Collision: scenes 1 and 2 fixed (no collision any more), scene 5 broken.
    assert (r["fixed_collision"], r["broken_collision"]) == (2, 1)
    assert r["p_collision"] == pytest.approx(binomtest(2, 3, 0.5).pvalue)
    # Success: scenes 1 and 4 fixed, scene 5 broken.
    assert (r["fixed_success"], r["broken_success"]) == (2, 1)
    assert r["change_success"] == pytest.approx(1 / 8)
    assert table.loc["seed 2", "p_collision"] == 1.0
    summary = paired.summarize_pairs(pairs, paired.pair_table(pairs), n_boot=500).set_index(
        "outcome")
    coll = summary.loc["collision"]
    assert (coll["better"], coll["worse"], coll["same"]) == (1, 0, 1)
    assert coll["mean_change"] == pytest.approx((-1 / 8 + 0) / 2)
    assert coll["change_lo"] <= coll["mean_change"] <= coll["change_hi"]
    text = paired.to_markdown(paired.pair_table(pairs), paired.summarize_pairs(
        pairs, paired.pair_table(pairs), n_boot=200), "cac", "cac+cert")
    assert "| safenav/AUV2D-v0 | seed 1 | 8 | 50.0 | 62.5 | +12.5 | 2 / 1 |" in text
    assert text.splitlines()[4].endswith("| n/a |")  # rows without interventions / steps


def test_intervened_share_of_the_other_methods_steps(tmp_path):
    rows = [{"env": ENV, "method": m, "variant": "seed 1", "seed": i, "repeat": 0,
             "outcome": S, "steps": 10 * (i + 1), "interventions": iv}
            for m, ivs in (("cac", (0, 0)), ("cac+cert", (3, 6))) for i, iv in enumerate(ivs)]
    pd.DataFrame(rows).to_csv(tmp_path / "episodes.csv", index=False)
    table = paired.pair_table(paired.load_pairs(tmp_path, "cac", "cac+cert"))
    assert table.loc[0, "other_intervened"] == pytest.approx(9 / 30)
    text = paired.to_markdown(table, paired.summarize_pairs(
        paired.load_pairs(tmp_path, "cac", "cac+cert"), table, n_boot=200), "cac", "cac+cert")
    assert text.splitlines()[4].endswith("| 30.0 |")


def test_only_scenes_both_methods_ran_are_paired_and_the_variant_filter_applies(tmp_path):
    d = _write(tmp_path, {("cac", "seed 1"): [S, C, S], ("cac+cert", "seed 1"): [S, S],
                          ("cac", "other"): [C], ("cac+cert", "other"): [S]})
    pairs = paired.load_pairs(d, "cac", "cac+cert", variant=r"^seed \d+$")
    assert len(pairs) == 2 and set(pairs["variant"]) == {"seed 1"}


def test_bad_input_says_what_to_pass(tmp_path):
    with pytest.raises(paired.PairedError, match=r"holding episodes\.csv"):
        paired.load_pairs(tmp_path, "cac", "cac+cert")
    d = _write(tmp_path, {("cac", "seed 1"): [S]})
    with pytest.raises(paired.PairedError, match=r"no rows of method 'cac\+cert'; its methods"):
        paired.load_pairs(d, "cac", "cac+cert")
    with pytest.raises(paired.PairedError, match="name two methods"):
        paired.load_pairs(d, "cac", "cac")
    with pytest.raises(paired.PairedError, match="not a regular expression"):
        paired.load_pairs(d, "cac", "cac+cert", variant="(")
    d = _write(tmp_path, {("cac", "a"): [S], ("cac+cert", "b"): [S]})
    with pytest.raises(paired.PairedError, match="evaluated by both"):
        paired.load_pairs(d, "cac", "cac+cert")


def test_main_writes_its_files(tmp_path, capsys):
    d = _write(tmp_path, {("cac", "seed 1"): [S, C], ("cac+cert", "seed 1"): [S, S]})
    paired.main([str(d), "--base", "cac", "--other", "cac+cert", "--boot", "200"])
    out = d / "paired_cac_vs_cac_cert"
    assert {p.name for p in out.iterdir()} == {"paired.csv", "paired_summary.csv", "paired.md"}
    assert "cac+cert against cac" in capsys.readouterr().out
    with pytest.raises(SystemExit, match=r"studies\.paired: .*no rows of method 'x'"):
        paired.main([str(d), "--base", "cac", "--other", "x"])


def _write_rows(d, rows):
    d.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(d / "episodes.csv", index=False)
    return d


def _rows(method, variant, outcomes, shortest=None):
    return [{"env": ENV, "method": method, "variant": variant, "seed": 100 + i, "repeat": 0,
             "outcome": o, **({} if shortest is None else {"shortest_path": shortest[i]})}
            for i, o in enumerate(outcomes)]


def test_two_study_directories_pair_on_shared_variants_and_scenes(tmp_path, capsys):
    a = _write_rows(tmp_path / "a", _rows("cac", "seed 1", [S, S, C], [10.0, 12.0, 9.0])
                    + _rows("cac", "seed 2", [S]))
    b = _write_rows(tmp_path / "b", _rows("goal_only", "seed 1", [C, S, C],
                                          [10.0, 12.0, 9.0]))
    pairs = paired.load_pairs([a, b], "cac", "goal_only")
    assert len(pairs) == 3 and set(pairs["variant"]) == {"seed 1"}
    assert "base_shortest_path" not in pairs  # used for the check, not carried on
    r = paired.pair_table(pairs).iloc[0]
    assert (r["base_collision"], r["other_collision"]) == (1 / 3, 2 / 3)
    assert (r["fixed_collision"], r["broken_collision"]) == (0, 1)
    paired.main([str(a), str(b), "--base", "cac", "--other", "goal_only", "--boot", "200"])
    assert (a / "paired_cac_vs_goal_only" / "paired.md").is_file()  # the first directory's
    assert "goal_only against cac" in capsys.readouterr().out


def test_unlike_scenes_or_a_run_in_two_studies_fail_with_what_to_pass(tmp_path):
    a = _write_rows(tmp_path / "a", _rows("cac", "seed 1", [S, S], [10.0, 12.0]))
    b = _write_rows(tmp_path / "b", _rows("goal_only", "seed 1", [S, S], [10.0, 7.5]))
    with pytest.raises(paired.PairedError, match=r"scene 101 of variant 'seed 1' is not the "
                                                  r"same scene.*1 pairs differ"):
        paired.load_pairs([a, b], "cac", "goal_only")
    c = _write_rows(tmp_path / "c", _rows("cac", "seed 1", [S, C]))
    with pytest.raises(paired.PairedError, match=r"'cac' has scene 100 of variant 'seed 1' "
                                                  r"twice, in \[.*\]: pass only one study"):
        paired.load_pairs([a, b, c], "cac", "goal_only")
    with pytest.raises(paired.PairedError, match="no study directory"):
        paired.load_pairs([], "cac", "goal_only")


def test_other_suffix_pairs_a_variant_rerun_with_one_option_changed(tmp_path, capsys):
    """--other-suffix: the other side is `<name><suffix>` of one method (a seed rerun with
    an option changed, in another study), paired with `<name>`; --variant matches `<name>`."""
    a = _write_rows(tmp_path / "a", _rows("cac", "seed 1", [C, C, S], [10.0, 12.0, 9.0])
                    + _rows("cac", "seed 2", [S, S], [3.0, 4.0]))
    b = _write_rows(tmp_path / "b", _rows("cac", "seed 1, new", [S, C, S], [10.0, 12.0, 9.0])
                    + _rows("cac", "seed 2, new", [C, S], [3.0, 4.0])
                    + _rows("cac", "seed 2, other", [S, S], [3.0, 4.0]))
    with pytest.raises(paired.PairedError, match="--other-suffix"):
        paired.load_pairs([a, b], "cac", "cac")
    pairs = paired.load_pairs([a, b], "cac", "cac", variant=r"^seed 1$", other_suffix=", new")
    assert len(pairs) == 3 and set(pairs["variant"]) == {"seed 1"}
    r = paired.pair_table(pairs).iloc[0]
    assert (r["base_collision"], r["other_collision"]) == (2 / 3, 1 / 3)
    assert (r["fixed_success"], r["broken_success"]) == (1, 0)
    both = paired.pair_table(paired.load_pairs([a, b], "cac", "cac", other_suffix=", new"))
    assert list(both["variant"]) == ["seed 1", "seed 2"]  # ", other" is neither side
    assert both.set_index("variant").loc["seed 2", "other_collision"] == 0.5
    with pytest.raises(paired.PairedError, match=r"no variant of method 'cac' ends with "
                                                  r"', newer'; its variants"):
        paired.load_pairs([a, b], "cac", "cac", other_suffix=", newer")
    paired.main([str(a), str(b), "--base", "cac", "--other", "cac", "--other-suffix", ", new",
                 "--boot", "200"])
    assert (a / "paired_cac_vs_cac_new" / "paired.md").is_file()
    assert "cac, new against cac" in capsys.readouterr().out
