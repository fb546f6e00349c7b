"""The packages import each other only as docs/architecture.md allows, with one import style and
no import cycle, neither between packages nor between modules (lazy imports inside functions
count: they hide a cycle, they do not remove it)."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("yardcore", "planner", "scanner", "sitl", "warehouse")
# The table of docs/architecture.md: who may import whom.
ALLOWED = {
    "yardcore": set(),
    "planner": {"yardcore"},
    "scanner": {"yardcore"},
    "sitl": {"yardcore", "planner", "scanner"},
    "warehouse": {"yardcore", "planner", "scanner"},
}
# What the airframe's daemon may load beyond the standard library (the `[onboard]` extra).
ONBOARD_THIRD_PARTY = {"numpy", "cv2", "zxingcpp", "pymavlink", "scipy", "shapely", "pyproj", "fastjsonschema", "tqdm",
                       "certifi", "cython_runtime"}  # pyproj's and Cython's own


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((REPO / pkg).rglob("*.py"))}


def _imports(path: Path, modules: frozenset[str] = frozenset()) -> set[str]:
    """Every absolute module name `path` imports, at any depth of the file.

    `from pkg import name` counts as importing `pkg.name` when that is one of `modules` (a
    submodule), else as importing `pkg`, as import-linter and pydeps read it.
    """
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                names.add(sub if sub in modules else node.module)
    return names


def _internal_edges() -> dict[str, set[str]]:
    modules = _modules()
    known = frozenset(modules)
    return {name: {m for m in _imports(path, known) if m in known and m != name} for name, path in modules.items()}


def test_packages_import_only_what_the_architecture_allows() -> None:
    offences = []
    for name, path in _modules().items():
        pkg = name.split(".")[0]
        for other in {m.split(".")[0] for m in _imports(path)} & set(PACKAGES):
            if other != pkg and other not in ALLOWED[pkg]:
                offences.append(f"{path.relative_to(REPO)} imports {other}")
    assert offences == []


def test_the_allowed_graph_has_no_cycle() -> None:
    _assert_acyclic({p: set(q) for p, q in ALLOWED.items()})


def test_no_module_imports_itself_through_others() -> None:
    _assert_acyclic(_internal_edges())


def _assert_acyclic(edges: dict[str, set[str]]) -> None:
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node: str) -> None:
        if state.get(node) == 1:
            raise AssertionError("import cycle: " + " → ".join(path[path.index(node):] + [node]))
        if state.get(node) == 2:
            return
        state[node] = 1
        path.append(node)
        for nxt in sorted(edges.get(node, ())):
            visit(nxt)
        path.pop()
        state[node] = 2

    for node in sorted(edges):
        visit(node)


def test_the_cycle_check_sees_a_lazy_import() -> None:
    with pytest.raises(AssertionError, match="a → b → a"):
        _assert_acyclic({"a": {"b"}, "b": {"a"}})


def test_one_import_style() -> None:
    """Absolute imports only, sorted in standard-library / third-party / first-party blocks (ruff)."""
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    assert ruff, "ruff is in the test extra; `make install` installs it"
    r = subprocess.run([ruff, "check", "--no-cache", "--output-format", "concise", str(REPO)],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-1000:]


def test_the_daemon_loads_only_the_onboard_stack() -> None:
    """`yard-scan run` on the airframe: no planner, no simulator, no warehouse, no MAVSDK or plotting."""
    code = ("import sys, scanner.daemon, scanner.cli, scanner.cli_run; "
            "print('\\n'.join(sorted({m.split('.')[0] for m in sys.modules})))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    loaded = set(r.stdout.split())
    assert not loaded & {"planner", "sitl", "warehouse", "mavsdk", "matplotlib", "fastapi", "sqlalchemy"}
    third_party = {m for m in loaded - set(sys.stdlib_module_names) - set(PACKAGES) if not m.startswith("_")}
    assert third_party <= ONBOARD_THIRD_PARTY | {"scanner", "yardcore"}, third_party - ONBOARD_THIRD_PARTY
