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


ALLOWED_PRIVATE: set[tuple[str, str, str]] = set()
"""(file, module, name) exceptions: none left (sim's advance_one is public now)."""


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


LIBRARY_ORDER = [
    "files", "params", "_generated", "_derive", "model", "control", "sim", "backends", "lanes", "reference", "observations",
    "task", "scenarios", "config", "core", "linear", "symbolic", "torch", "render", "env", "vector", "sb3", "rllib", "evaluation", "cli",
]  # fmt: skip
"""pour_env's modules in the order of README's Layout table: data flows one way, down this list."""


def test_library_modules_import_only_those_before_them():
    root = pathlib.Path(__file__).resolve().parents[1] / "pour_env"
    assert sorted(LIBRARY_ORDER) == sorted(p.stem for p in root.glob("*.py") if p.stem != "__init__")
    for k, name in enumerate(LIBRARY_ORDER):
        tree = ast.parse((root / f"{name}.py").read_text())
        used = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pour_env."):
                used.add(node.module.split(".")[1])
            elif isinstance(node, ast.ImportFrom) and node.module == "pour_env":
                used |= {a.name for a in node.names if a.name in LIBRARY_ORDER}
        later = used & set(LIBRARY_ORDER[k + 1 :])
        assert not later, f"pour_env/{name}.py imports {sorted(later)}, which come after it"
