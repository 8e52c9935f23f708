"""The journal survives a torn last line; atomic files appear whole or not at all."""

from __future__ import annotations

import json

import pytest

from studies.store import Journal, atomic_write, atomic_write_text


def _rec(seed: int, repeat: int = 0) -> dict:
    return {"run_hash": "abc", "seed": seed, "repeat": repeat, "outcome": "success"}


def test_journal_round_trip_and_dedup(tmp_path):
    with Journal(tmp_path / "j.jsonl") as j:
        for s in range(3):
            j.append(_rec(s))
    with open(tmp_path / "j.jsonl", "a") as f:  # a duplicate key, as a buggy writer might add
        f.write(json.dumps(_rec(1)) + "\n")
    with Journal(tmp_path / "j.jsonl") as j:
        assert j.dropped_torn == 0
        assert [r["seed"] for r in j.records] == [0, 1, 2]
        assert j.done() == {("abc", 0, 0), ("abc", 1, 0), ("abc", 2, 0)}


@pytest.mark.parametrize("tail", ['{"run_hash": "abc", "se', '{"run_hash": "abc"}garbage\n'])
def test_journal_drops_torn_tail_and_appends_cleanly(tmp_path, tail):
    path = tmp_path / "j.jsonl"
    with Journal(path) as j:
        j.append(_rec(0))
        j.append(_rec(1))
    with open(path, "a") as f:
        f.write(tail)
    with Journal(path) as j:
        assert j.dropped_torn == 1
        assert len(j.records) == 2
        j.append(_rec(2))
    lines = path.read_text().splitlines()
    assert [json.loads(x)["seed"] for x in lines] == [0, 1, 2]


def test_atomic_write_leaves_old_file_on_error(tmp_path):
    path = tmp_path / "out.txt"
    atomic_write_text(path, "old")
    with pytest.raises(RuntimeError), atomic_write(path) as f:
        f.write("half of the new")
        raise RuntimeError("killed")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]  # no temporary left behind
