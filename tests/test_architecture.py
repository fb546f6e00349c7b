"""The packages import each other only as docs/architecture.md allows, and never in a cycle."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("planner", "scanner", "sitl", "warehouse")
ALLOWED = {
    "planner": set(),
    "scanner": {"planner"},
    "sitl": {"planner", "scanner"},
    "warehouse": {"planner", "scanner"},
}


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names & set(PACKAGES)


def test_packages_import_only_what_the_architecture_allows() -> None:
    offences = []
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            for other in imported_packages(path) - {pkg} - ALLOWED[pkg]:
                offences.append(f"{path.relative_to(REPO)} imports {other}")
    assert offences == []


def test_the_allowed_graph_has_no_cycle() -> None:
    seen: dict[str, int] = {}

    def visit(p: str) -> None:
        assert seen.get(p) != 1, f"cycle through {p}"
        if seen.get(p) == 2:
            return
        seen[p] = 1
        for q in ALLOWED[p]:
            visit(q)
        seen[p] = 2

    for p in PACKAGES:
        visit(p)
