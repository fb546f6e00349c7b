"""A wheel carries the data the code reads at run time: the twin schema, the warehouse's
migrations, templates and static files (installed code cannot read the source tree)."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_wheel_ships_the_package_data(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                        "-w", str(tmp_path), str(REPO)], capture_output=True, text=True, timeout=280)
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = tmp_path.glob("yardscan-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {"scanner/twin.schema.json", "warehouse/migrations/env.py",
                "warehouse/migrations/versions/0001_initial_schema.py", "warehouse/web/static/app.js",
                "warehouse/web/static/app.css", "warehouse/web/templates/yard.html"}
    assert expected <= names, expected - names
    templates = {p.name for p in (REPO / "warehouse/web/templates").iterdir()}
    assert {f"warehouse/web/templates/{t}" for t in templates} <= names
