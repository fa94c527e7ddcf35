"""``pour bench --against TREE``: each tree's figures come from processes that imported that tree; ``--compile-events``."""

import json
import pathlib
import shutil

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_bench_against_times_each_tree_in_its_own_processes(pour, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(ROOT / "pour_env", other / "pour_env", ignore=shutil.ignore_patterns("__pycache__"))
    out = tmp_path / "against.json"
    r = pour("bench", "--against", str(other), "--pairs", "1", "--no-cold", "--json", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["trees"] == {"against": str(other.resolve()), "this": str(ROOT)}
    for tree in ("against", "this"):
        assert set(res["vector"][tree]) == {"64", "1024"}
        assert all(len(v) == 1 and v[0] > 0 for v in res["vector"][tree].values())
    assert "this higher in" in r.stdout and res["cold"] == {"against": [], "this": []}
    for tree in ("against", "this"):  # every timing's process imported its own tree
        assert len(res["imported"][tree]) == 2
        assert all(pathlib.Path(p).resolve().is_relative_to(res["trees"][tree]) for p in res["imported"][tree])


@pytest.mark.slow
def test_bench_compile_events_cover_the_three_phases_of_the_cold_start(pour, tmp_path):
    out = tmp_path / "events.json"
    r = pour("bench", "--compile-events", "--json", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    events = json.loads(out.read_text())["compile_events"]
    assert {e[0] for e in events} == {"import and reset", "first step", "vector env"}  # an empty cache: all compile
    assert all(e[2] >= 0 and e[3] > 0 for e in events)
    assert any(e[1].startswith("pour_env.") and e[2] == 0 for e in events if e[0] == "first step")
    assert "first step:" in r.stdout and "s compiling" in r.stdout
