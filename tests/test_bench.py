"""``pour bench --against TREE``: each tree's figures come from processes that imported that tree."""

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
