"""The docs' commands run as written, and their links lead somewhere.

A fenced shell block directly after a line `<!-- runnable -->` in README.md or docs/*.md is
run with bash (`set -euo pipefail`), as written, in a fresh working folder that holds a copy of
the repository's `missions/` and, as the README's "your own yard", `my-yard.geojson` (a copy of
the demo yard), with the venv's `bin/` first on PATH; it must exit 0 within its timeout. Blocks
that need PX4, a long flight, a server left running or a GUI are not marked. Every marker must
sit right above a shell block (a marker anywhere else fails, so none is skipped silently), and
a runnable block may name no host but the loopback.

Every relative link and image in those files must point at a file that exists and, for a
Markdown file with an anchor, at one of its headings.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
# The marker, also when spelt loosely, but not when quoted in inline code (`<!-- runnable -->`).
MARKER = re.compile(r"(?<!`)<!--\s*runnable\s*-->(?!`)")
SHELLS = {"sh", "bash", "shell"}
FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})(?P<info>.*)$")
BLOCK_TIMEOUT_S = 60
LOOPBACK = {"", "127.0.0.1", "localhost", "[::1]"}


@dataclass(frozen=True)
class Block:
    path: Path
    line: int  # 1-based line of the opening fence
    lang: str
    code: str
    runnable: bool

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(REPO)}:{self.line}"


def fenced_blocks(path: Path) -> list[Block]:
    """Every fenced code block of a Markdown file, with whether a marker line stands right above it."""
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence = m.group("indent"), m.group("fence")
        j = i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            j += 1
        body = [ln[len(indent):] if ln.startswith(indent) else ln.lstrip() for ln in lines[i + 1:j]]
        marked = i > 0 and MARKER.fullmatch(lines[i - 1].strip()) is not None
        blocks.append(Block(path, i + 1, m.group("info").strip().split(" ")[0].lower(), "\n".join(body) + "\n",
                            marked))
        i = j + 1
    return blocks


def runnable_blocks() -> list[Block]:
    return [b for doc in DOCS for b in fenced_blocks(doc) if b.runnable]


RUNNABLE = runnable_blocks()


def test_every_marker_is_right_above_a_shell_block() -> None:
    found: dict[Path, int] = {}
    for b in RUNNABLE:
        found[b.path] = found.get(b.path, 0) + 1
        assert b.lang in SHELLS, f"{b.where}: a runnable block must be a shell block (```sh), not {b.lang!r}"
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        markers = [text.count("\n", 0, m.start()) + 1 for m in MARKER.finditer(text)]
        assert len(markers) == found.get(doc, 0), (
            f"{doc.relative_to(REPO)}: {len(markers)} runnable marker(s) (lines {markers}) but "
            f"{found.get(doc, 0)} marked block(s): a marker must be the line right above a fenced block")
    assert len(RUNNABLE) >= 8, [b.where for b in RUNNABLE]


def test_runnable_blocks_stay_on_the_loopback() -> None:
    for b in RUNNABLE:
        for m in re.finditer(r"\b[a-z][a-z0-9+.-]*://(\[[^\]]*\]|[^/\s:'\"]*)", b.code):
            assert m.group(1) in LOOPBACK, f"{b.where}: {m.group(0)} reaches beyond the loopback"


def _workdir(tmp: Path) -> Path:
    shutil.copytree(REPO / "missions", tmp / "missions")
    shutil.copyfile(REPO / "missions" / "demo-yard.geojson", tmp / "my-yard.geojson")
    return tmp


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("YARDSCAN_")}
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["MPLBACKEND"] = "Agg"
    env.pop("DISPLAY", None)
    return env


def _kill_group(pid: int) -> None:
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


@pytest.mark.slow
@pytest.mark.parametrize("block", RUNNABLE, ids=[b.where for b in RUNNABLE])
def test_runnable_block_runs(block: Block, tmp_path: Path) -> None:
    work = _workdir(tmp_path)
    script = "set -euo pipefail\n" + block.code
    proc = subprocess.Popen(["bash", "-c", script], cwd=work, env=_env(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=BLOCK_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        _kill_group(proc.pid)
        out, err = proc.communicate()
        pytest.fail(f"{block.where}: still running after {BLOCK_TIMEOUT_S} s\n{block.code}\n{out[-2000:]}{err[-2000:]}")
    finally:
        _kill_group(proc.pid)  # nothing a block started outlives it
    assert proc.returncode == 0, (f"{block.where}: exit {proc.returncode}\n{textwrap.indent(block.code, '  ')}\n"
                                  f"stdout:\n{out[-3000:]}\nstderr:\n{err[-3000:]}")


# ---------------------------------------------------------------- links

LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def _prose(path: Path) -> str:
    """The file without its fenced blocks and inline code spans, where brackets are not links."""
    lines = path.read_text(encoding="utf-8").splitlines()
    keep, fence = [], None
    for ln in lines:
        m = FENCE.match(ln)
        if fence is None and m:
            fence = m.group("fence")
            keep.append("")
        elif fence is not None and ln.strip().startswith(fence):
            fence = None
            keep.append("")
        else:
            keep.append("" if fence is not None else ln)
    return re.sub(r"(`+)(?:(?!\1).)+?\1", "", "\n".join(keep))


def github_anchors(path: Path) -> set[str]:
    """The anchors GitHub gives a Markdown file's headings (lower case, punctuation dropped, spaces → -)."""
    anchors: set[str] = set()
    seen: dict[str, int] = {}
    for ln in _headings(path):
        slug = re.sub(r"[^\w\- ]", "", ln.strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


def _headings(path: Path) -> list[str]:
    out, fence = [], None
    for ln in path.read_text(encoding="utf-8").splitlines():
        m = FENCE.match(ln)
        if fence is None and m:
            fence = m.group("fence")
        elif fence is not None and ln.strip().startswith(fence):
            fence = None
        elif fence is None and re.match(r"^#{1,6} ", ln):
            text = ln.lstrip("#").strip()
            text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)  # a link in a heading keeps its text
            out.append(text)
    return out


def test_every_relative_link_points_at_a_file() -> None:
    broken = []
    checked = 0
    for doc in DOCS:
        for m in LINK.finditer(_prose(doc)):
            target = m.group(1)
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:
                continue
            file_part, _, anchor = target.partition("#")
            dest = doc if not file_part else (doc.parent / file_part).resolve()
            checked += 1
            if not dest.exists():
                broken.append(f"{doc.relative_to(REPO)}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in github_anchors(dest):
                broken.append(f"{doc.relative_to(REPO)}: {target} (no such heading in {dest.name})")
    assert checked > 20
    assert broken == []
