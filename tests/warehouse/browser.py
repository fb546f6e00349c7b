"""The system Chromium (Debian's `chromium` package) for the warehouse's browser tests.

Playwright drives it through `executable_path`; Playwright's own browser downloads are never
used (`playwright install` must not run: CI has no network for it and pins no revision).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from playwright.sync_api import Browser, Playwright


def _is_executable(path: str | os.PathLike[str]) -> bool:
    return Path(path).is_file() and os.access(path, os.X_OK)


def chromium_executable() -> str | None:
    """$CHROMIUM_PATH if set (and only that), else /usr/bin/chromium, else chromium / chromium-browser on PATH."""
    override = os.environ.get("CHROMIUM_PATH")
    if override:
        return override if _is_executable(override) else None
    if _is_executable("/usr/bin/chromium"):
        return "/usr/bin/chromium"
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


def reason_chromium_missing() -> str | None:
    """Why `launch` cannot work here, or None when it can."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright (Python) is not installed (pip install -e '.[test]')"
    if chromium_executable() is None:
        override = os.environ.get("CHROMIUM_PATH")
        if override:
            return f"CHROMIUM_PATH={override} is not an executable file"
        return "Chromium not found (/usr/bin/chromium, chromium, chromium-browser): run `make system-deps` or set CHROMIUM_PATH"
    return None


# Headless, on a closed network, possibly as root (CI): nothing phones home, no GPU, no QUIC,
# /tmp instead of a small /dev/shm. Chromium refuses to start as root with its sandbox on.
CHROMIUM_ARGS: list[str] = [
    *(["--no-sandbox"] if os.geteuid() == 0 else []),
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
]


def launch(playwright: Playwright) -> Browser:
    """`playwright.chromium.launch(...)` on the system Chromium, headless. Close it (or its context manager) yourself."""
    executable = chromium_executable()
    if executable is None:
        raise RuntimeError(reason_chromium_missing() or "Chromium not found")
    return playwright.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS, headless=True)
