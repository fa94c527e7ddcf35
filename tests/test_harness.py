"""The test helpers themselves (conftest.py): child processes run this tree, the in-process CLI runner
reports what a process would."""

import os
import pathlib

import pour_env

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_child_processes_import_the_tree_under_test(child_env, run_python, tmp_path):
    """Run from elsewhere, a child still imports pour_env from this repository, not an installed copy."""
    assert child_env["PYTHONPATH"].split(os.pathsep)[0] == str(ROOT)  # first, whatever the parent's PYTHONPATH
    r = run_python("-c", "import pour_env; print(pour_env.__file__)", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert pathlib.Path(r.stdout.strip()) == ROOT / "pour_env" / "__init__.py"
    assert pathlib.Path(pour_env.__file__) == ROOT / "pour_env" / "__init__.py"  # and so does this process


def test_in_process_cli_gives_the_exit_status_and_both_streams(pour, tmp_path):
    r = pour("pur", cwd=tmp_path)  # argparse exits: SystemExit(2) becomes the status
    assert r.returncode == 2 and r.stdout == "" and "invalid choice: 'pur'" in r.stderr
    r = pour("--help", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.startswith("usage: pour") and r.stderr == ""
    (tmp_path / "bad.yml").write_text("a: [\n")
    r = pour("train", "--config", "bad.yml", cwd=tmp_path)  # a relative path is read from cwd
    assert r.returncode == 2 and "not valid YAML" in r.stderr, r.stderr
