"""The results files of the benchmarks: one header, one atomic write, shared by every benchmark.

Every benchmark writes `benchmarks/results/<name>.md` itself, so no number in the docs is
typed in by hand: the file says when it was made, by which command, on how many cores, under
what load and conditions, then holds what the benchmark printed.

* `Report` — for a benchmark that prints its results line by line: `report.print(...)` prints
  and keeps each line, `report.write()` puts the header above them and writes the file.
* `header(...)` and `write_results(...)` — for a benchmark that builds its Markdown itself.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import sys
import time
from collections.abc import Iterable
from pathlib import Path

from yardcore.atomic_io import write_text_atomic

ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = ROOT / "benchmarks" / "results"


def results_path(name: str) -> Path:
    """`benchmarks/results/<name>.md`."""
    return RESULTS_DIR / f"{name}.md"


def command_line(argv: list[str] | None = None) -> str:
    """How this benchmark was started, as one would type it from the repository's root."""
    argv = list(sys.argv if argv is None else argv)
    script = Path(argv[0]).resolve() if argv else Path("?")
    try:
        shown = str(script.relative_to(ROOT))
    except ValueError:
        shown = str(script)
    return " ".join(["python", shown, *argv[1:]])


def load_average() -> tuple[float, float, float]:
    """The machine's 1, 5 and 15-minute load averages."""
    return os.getloadavg()


def _load(values: tuple[float, float, float]) -> str:
    return " / ".join(f"{v:.2f}" for v in values)


def machine() -> str:
    """The cores, the platform and the Python the numbers were measured on."""
    return (f"os.cpu_count() = {os.cpu_count()} · {platform.machine()} {platform.system()} {platform.release()} · "
            f"Python {platform.python_version()}")


def header(title: str, conditions: Iterable[str], *, command: str | None = None,
           load_start: tuple[float, float, float] | None = None, elapsed_s: float | None = None,
           when: dt.datetime | None = None) -> str:
    """The top of a results file: title, command, date, machine, load average and conditions.

    The load average is read now (the end of the run); `load_start` adds the one at its start.
    """
    when = when or dt.datetime.now(dt.UTC)
    load = f"load average (1 / 5 / 15 min) {_load(load_average())} at the end"
    if load_start is not None:
        load = f"load average (1 / 5 / 15 min) {_load(load_start)} at the start, {_load(load_average())} at the end"
    run = f" · whole run {elapsed_s:.0f} s" if elapsed_s is not None else ""
    lines = [
        f"# {title}",
        "",
        f"Made by `{command or command_line()}` on {when.strftime('%Y-%m-%d %H:%M UTC')}.",
        f"Machine: {machine()} · {load}{run} (other work on the machine shares its cores).",
        "",
        "## Conditions",
        "",
        *[f"- {c}" for c in conditions],
        "",
    ]
    return "\n".join(lines) + "\n"


def write_results(name_or_path: str | Path, text: str) -> Path:
    """Write `text` atomically to `benchmarks/results/<name>.md` (or to a path) and say so."""
    path = results_path(name_or_path) if isinstance(name_or_path, str) else Path(name_or_path)
    write_text_atomic(path, text if text.endswith("\n") else text + "\n")
    try:
        shown = path.resolve().relative_to(ROOT)
    except ValueError:
        shown = path
    print(f"wrote {shown}", flush=True)
    return path


class Report:
    """A results file built from what a benchmark prints.

    The header (machine, load at the start, conditions) is printed at once; every
    `print`ed line goes to stdout and into the file; `write` adds the load at the end.
    """

    def __init__(self, name: str, title: str, conditions: Iterable[str] = (), *, path: Path | None = None) -> None:
        self.name = name
        self.title = title
        self.conditions = list(conditions)
        self.path = path or results_path(name)
        self.command = command_line()
        self.when = dt.datetime.now(dt.UTC)
        self.load_start = load_average()
        self.t0 = time.perf_counter()
        self.lines: list[str] = []
        print(f"# {title}\n\n{self.command} · {machine()} · load average {_load(self.load_start)}", flush=True)
        for c in self.conditions:
            print(f"- {c}", flush=True)
        print(flush=True)

    def condition(self, text: str) -> None:
        """One more condition, known only once the run has started (e.g. a baseline skipped)."""
        self.conditions.append(text)
        print(f"- {text}", flush=True)

    def print(self, text: str = "") -> None:
        print(text, flush=True)
        self.lines.append(text)

    def text(self) -> str:
        top = header(self.title, self.conditions, command=self.command, load_start=self.load_start,
                     elapsed_s=time.perf_counter() - self.t0, when=self.when)
        return top + "## Results\n\n" + "\n".join(self.lines).strip("\n") + "\n"

    def write(self) -> Path:
        print(f"\nload average {_load(load_average())} at the end, {time.perf_counter() - self.t0:.0f} s", flush=True)
        return write_results(self.path, self.text())
