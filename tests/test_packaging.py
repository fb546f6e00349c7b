"""The wheel, as a user installs it.

A wheel carries the data the code reads at run time: the plan, scenario and twin schemas, the
warehouse's migrations, templates and static files (installed code cannot read the source tree).
It installs with only the extras a use needs: the airframe's `yardscan[onboard]` runs the daemon
without the planner's, the simulator's or the warehouse's stack, and `[plan]` on top of it
plans a yard; in both, a plan or twin off its schema is refused with one line and exit 2.

The fresh venv is filled from a wheelhouse repacked from the distributions installed in the venv
running the tests (`make install` installs every extra), so the install is offline and takes
seconds; pip falls back to its index only for what that venv lacks.
"""

from __future__ import annotations

import base64
import email.parser
import hashlib
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.tags import sys_tags
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[1]
# What the airframe must not carry: the planner's plotting and MAVSDK, the plan schema checker,
# the simulator's QR writer, the warehouse's server and database stack.
# Distribution name: module name.
NOT_ONBOARD = {"matplotlib": "matplotlib", "mavsdk": "mavsdk", "jsonschema": "jsonschema", "segno": "segno",
               "httpx": "httpx", "fastapi": "fastapi", "starlette": "starlette", "uvicorn": "uvicorn",
               "sqlalchemy": "sqlalchemy", "alembic": "alembic", "psycopg": "psycopg", "jinja2": "jinja2",
               "argon2-cffi": "argon2"}
SMALL_YARD = {"type": "FeatureCollection", "features": [
    {"type": "Feature", "properties": {"role": "yard", "name": "packaging test yard"},
     "geometry": {"type": "Polygon", "coordinates": [[[6.76, 51.43], [6.7606, 51.43], [6.7606, 51.4303],
                                                      [6.76, 51.4303], [6.76, 51.43]]]}},
    {"type": "Feature", "properties": {"role": "dock"},
     "geometry": {"type": "Point", "coordinates": [6.7601, 51.4301]}},
]}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Built from a copy of the tree: setuptools builds in place, and a build/ left in the
    # checkout would carry files since deleted into the next wheel.
    src = tmp_path_factory.mktemp("src") / "yardscan"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "out", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis"))
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(src)],
                       capture_output=True, text=True, timeout=280)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = out.glob("yardscan-*.whl")
    return whl


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_wheel_ships_the_package_data(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {"planner/plan.schema.json", "scanner/twin.schema.json", "sitl/scenario.schema.json",
                "warehouse/migrations/env.py", "warehouse/migrations/versions/0001_initial_schema.py",
                "warehouse/web/static/app.js", "warehouse/web/static/app.css", "warehouse/web/templates/yard.html"}
    assert expected <= names, expected - names
    templates = {p.name for p in (REPO / "warehouse/web/templates").iterdir()}
    assert {f"warehouse/web/templates/{t}" for t in templates} <= names
    assert not any(n.startswith("docs/") for n in names)


# --------------------------------------------------------------------------- the wheelhouse


def _wheel_requirements(wheel: Path, extras: set[str]) -> list[Requirement]:
    """The wheel's requirements with `extras` (its self-references, e.g. yardscan[plan], expanded)."""
    z = zipfile.ZipFile(wheel)
    (meta_name,) = [n for n in z.namelist() if n.endswith(".dist-info/METADATA")]
    meta = email.parser.Parser().parsestr(z.read(meta_name).decode("utf-8"))
    own = canonicalize_name(meta["Name"])
    out: list[Requirement] = []
    todo, done = set(extras), set()
    while todo:
        extra = todo.pop()
        done.add(extra)
        for line in meta.get_all("Requires-Dist") or []:
            req = Requirement(line)
            if req.marker is not None and not req.marker.evaluate({"extra": extra}):
                continue
            if canonicalize_name(req.name) == own:
                todo |= set(req.extras) - done
            elif req not in out:
                out.append(req)
    return out


def _installed_closure(reqs: list[Requirement]) -> tuple[list[importlib.metadata.Distribution], list[str]]:
    """(the installed distributions `reqs` need, transitively; the names it lacks or has off-spec)."""
    found: dict[str, importlib.metadata.Distribution] = {}
    missing: list[str] = []
    todo, seen = list(reqs), set()
    while todo:
        req = todo.pop()
        name = canonicalize_name(req.name)
        if (name, frozenset(req.extras)) in seen:
            continue
        seen.add((name, frozenset(req.extras)))
        try:
            dist = importlib.metadata.distribution(name)
        except importlib.metadata.PackageNotFoundError:
            missing.append(name)
            continue
        if not req.specifier.contains(dist.version, prereleases=True):
            missing.append(name)
            continue
        found[name] = dist
        for line in dist.requires or []:
            sub = Requirement(line)
            if sub.marker is None or any(sub.marker.evaluate({"extra": e}) for e in (req.extras or {""})):
                todo.append(sub)
    return list(found.values()), missing


def _repack(dist: importlib.metadata.Distribution, dest: Path) -> Path:
    """An installed distribution as a wheel again (stored, not compressed: it is only unpacked here).

    Files outside site-packages (console scripts, which pip writes anew from entry_points.txt)
    and byte code are left out; INSTALLER, REQUESTED and direct_url.json too; RECORD is rewritten.
    """
    wheel_meta = dist.read_text("WHEEL") or ""
    tags = [line.split(":", 1)[1].strip() for line in wheel_meta.splitlines() if line.startswith("Tag:")]
    supported = {str(t) for t in sys_tags()}
    tag = next((t for t in tags if t in supported), tags[0] if tags else "py3-none-any")
    name = re.sub(r"[-_.]+", "_", dist.metadata["Name"])
    out = dest / f"{name}-{dist.version}-{tag}.whl"
    if out.exists():
        return out
    base = Path(str(dist.locate_file("")))
    record, info = [], None
    part = out.with_suffix(".part")
    with zipfile.ZipFile(part, "w", zipfile.ZIP_STORED) as z:
        for f in dist.files or []:
            rel = str(f)
            if rel.startswith("..") or "__pycache__" in f.parts or rel.endswith(".pyc"):
                continue
            if f.parts[0].endswith(".dist-info"):
                info = f.parts[0]
                if f.name in {"INSTALLER", "REQUESTED", "direct_url.json", "RECORD"}:
                    continue
            data = (base / rel).read_bytes()
            z.writestr(rel, data)
            digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            record.append(f"{rel},sha256={digest},{len(data)}")
        assert info is not None, f"{dist.metadata['Name']} has no .dist-info in its RECORD"
        record.append(f"{info}/RECORD,,")
        z.writestr(f"{info}/RECORD", "\n".join(record) + "\n")
    part.rename(out)
    return out


# --------------------------------------------------------------------------- the fresh venv


class FreshVenv:
    """A venv made by `python -m venv` (no system site-packages), filled by this venv's pip."""

    def __init__(self, root: Path, wheelhouse: Path, offline: bool) -> None:
        self.root, self.wheelhouse, self.offline = root, wheelhouse, offline
        # --without-pip: pip here installs into it (`pip --python`), which saves ensurepip's seconds.
        subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)], check=True, timeout=120)
        self.bin = root / "bin"
        self.env = {k: v for k, v in os.environ.items() if k not in {"PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME"}}
        self.env["PATH"] = f"{self.bin}{os.pathsep}{self.env.get('PATH', '')}"
        self.env["VIRTUAL_ENV"] = str(root)

    def install(self, target: str) -> None:
        cmd = [sys.executable, "-m", "pip", "--python", str(self.bin / "python"), "install", "-q", "--no-compile",
               "--disable-pip-version-check", "--find-links", str(self.wheelhouse)]
        r = subprocess.run(cmd + (["--no-index"] if self.offline else []) + [target],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-3000:]

    def run(self, cwd: Path, *argv: str) -> subprocess.CompletedProcess[str]:
        # cwd is outside the repository, so nothing can be imported from the source tree.
        return subprocess.run([str(self.bin / argv[0]), *argv[1:]], cwd=cwd, env=self.env,
                              capture_output=True, text=True, timeout=300)

    def distributions(self, cwd: Path) -> set[str]:
        r = self.run(cwd, "python", "-c", "import importlib.metadata as m, json; "
                     "print(json.dumps([d.metadata['Name'] for d in m.distributions()]))")
        assert r.returncode == 0, r.stderr
        return {canonicalize_name(n) for n in json.loads(r.stdout)}


DAEMON_IMPORTS = """
import json, sys
import scanner.cli, scanner.cli_run, scanner.daemon
import scanner.footprint, scanner.graph, scanner.pipeline, scanner.twin, scanner.twin_io
import scanner.upload, scanner.video_io
from pymavlink import mavutil
print(json.dumps({"daemon": scanner.daemon.__file__, "modules": sorted({m.split(".")[0] for m in sys.modules})}))
"""


def _one_line_error(r: subprocess.CompletedProcess[str], prog: str, words: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error:") and words in lines[0], r.stderr


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_onboard_alone_runs_the_daemon_and_plan_adds_the_planner(wheel: Path, tmp_path: Path) -> None:
    import cv2

    from tests.scanner.synth import grid_scene

    timings: dict[str, float] = {}
    t0 = last = time.monotonic()

    def lap(step: str) -> None:
        nonlocal last
        now = time.monotonic()
        timings[step] = round(now - last, 1)
        last = now

    work = tmp_path / "work"
    frames = work / "frames"
    frames.mkdir(parents=True)
    image, drawn = grid_scene(1280, 720, 6, 6.0, seed=8)
    ids = {d.payload for d in drawn}
    for i in range(3):
        cv2.imwrite(str(frames / f"f{i:02d}.png"), image)
    cv2.imwrite(str(work / "tags.png"), image)
    (work / "yard.geojson").write_text(json.dumps(SMALL_YARD))

    wheelhouse = tmp_path / "wheelhouse"
    wheelhouse.mkdir()
    venv_root = tmp_path / "venv"
    try:
        dists, missing = _installed_closure(_wheel_requirements(wheel, {"onboard", "plan"}))
        for dist in dists:
            _repack(dist, wheelhouse)
        venv = FreshVenv(venv_root, wheelhouse, offline=not missing)
        lap("wheelhouse and venv")

        # ---- the airframe: [onboard] only
        venv.install(f"{wheel}[onboard]")
        lap("install [onboard]")
        installed = venv.distributions(work)
        assert not installed & set(NOT_ONBOARD), installed & set(NOT_ONBOARD)
        r = venv.run(work, "python", "-c", DAEMON_IMPORTS)
        assert r.returncode == 0, r.stderr[-3000:]
        loaded = json.loads(r.stdout)
        assert loaded["daemon"].startswith(str(venv_root)), loaded["daemon"]
        heavy = set(loaded["modules"]) & (set(NOT_ONBOARD.values()) | {"planner", "sitl", "warehouse"})
        assert not heavy, heavy
        r = venv.run(work, "yard-scan", "--help")
        assert r.returncode == 0 and "run" in r.stdout, r.stderr[-2000:]
        r = venv.run(work, "yard-scan", "run", "--source", "frames", "--mavlink", "none", "--out", "run-twin.json",
                     "--no-progress")
        assert r.returncode == 0, r.stderr[-3000:]
        assert json.loads(r.stdout.strip().splitlines()[-1])["products"] == len(ids)
        # A twin off its schema in --out is refused before anything runs: the twin schema is checked.
        twin = json.loads((work / "run-twin.json").read_text())
        twin["products"][0]["flag"] = "maybe"
        (work / "bad-twin.json").write_text(json.dumps(twin))
        r = venv.run(work, "yard-scan", "run", "--source", "frames", "--mavlink", "none", "--out", "bad-twin.json",
                     "--no-progress")
        _one_line_error(r, "yard-scan", "fails the twin schema at products/0/flag")
        lap("onboard: imports, --help, run, bad twin")

        # ---- the planner's laptop: [plan] on top
        venv.install(f"{wheel}[onboard,plan]")
        lap("install [plan]")
        r = venv.run(work, "yard-plan", "plan", "yard.geojson", "-o", "out/yard")
        assert r.returncode == 0, r.stderr[-3000:]
        assert {"plan.json", "sortie-01.plan", "path.geojson", "preview.png"} <= {
            p.name for p in (work / "out/yard").iterdir()}
        lap("yard-plan plan")
        # A plan off its schema is refused by jsonschema (the message is only the schema check's).
        plan = json.loads((work / "out/yard/plan.json").read_text())
        plan["sorties"][0]["waypoints"][1]["kind"] = "hover"
        (work / "bad-plan").mkdir()
        (work / "bad-plan/plan.json").write_text(json.dumps(plan))
        r = venv.run(work, "yard-plan", "fly", "bad-plan")
        _one_line_error(r, "yard-plan", "schema violation at sorties/0/waypoints/1/kind")
        lap("yard-plan fly on a bad plan")
        r = venv.run(work, "yard-scan", "detect", "tags.png")
        assert r.returncode == 0, r.stderr[-3000:]
        assert f"{len(ids)} tags" in r.stdout and all(i in r.stdout for i in ids), r.stdout
        r = venv.run(work, "yard-scan", "frames", "frames", "--out", "twin.json", "--no-progress")
        assert r.returncode == 0, r.stderr[-3000:]
        assert {p["id"] for p in json.loads((work / "twin.json").read_text())["products"]} == ids
        lap("yard-scan detect, frames")
    finally:
        shutil.rmtree(venv_root, ignore_errors=True)
        shutil.rmtree(wheelhouse, ignore_errors=True)
    timings["total"] = round(time.monotonic() - t0, 1)
    print("packaging timings (s):", json.dumps(timings))
