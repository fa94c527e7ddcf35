"""Imports follow the layers of DESIGN.md: controllers (baselines, agents) never import the jobs (benchmarks),
and baselines/, agents/, benchmarks/ import no private name from another module."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _imports(path: pathlib.Path):
    """(module, names) of every import statement in ``path``, at any depth (lazy imports too)."""
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module, [a.name for a in node.names]


def _files(*packages):
    return sorted(p for pkg in packages for p in (ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("package, forbidden", [("agents", ("benchmarks",)), ("baselines", ("agents", "benchmarks"))])
def test_controllers_never_import_the_jobs(package, forbidden):
    files = _files(package)
    assert files
    bad = [
        f"{path.relative_to(ROOT)} imports {module}"
        for path in files
        for module, _ in _imports(path)
        if module.split(".")[0] in forbidden
    ]
    assert bad == []


ALLOWED_PRIVATE = {("baselines/objective.py", "pour_env.sim", "_advance_one")}
"""Left to the sim's owner, who renames it advance_one."""


def test_no_private_name_is_imported_across_modules():
    bad = []
    for path in _files("baselines", "agents", "benchmarks"):
        rel = str(path.relative_to(ROOT))
        for module, names in _imports(path):
            parts = module.split(".") + names
            private = [p for p in parts if p.startswith("_") and not p.startswith("__")]
            for p in private:
                if (rel, module, p) not in ALLOWED_PRIVATE:
                    bad.append(f"{rel}: {module} {p}")
    assert bad == []
