"""A loopback-only network namespace of its own, for running PX4 SITL and every client of it.

`LoopbackNamespace` creates a fresh network namespace (``unshare --net``) that holds nothing but
``lo``, brought up. A small holder process keeps it alive; the namespace is gone once the holder
and every process started in it have ended, so a crashed test leaves nothing behind (unlike
``ip netns add``, whose bind mount outlives its creator).

Processes run inside through `command` (``nsenter --net=/proc/PID/ns/net -- ARGV``). Sockets of
this process are opened inside through `call`, which runs a function on a thread that has joined
the namespace (a network namespace is a per-thread attribute on Linux; a socket keeps the
namespace it was created in, whichever thread uses it later).

Needs root (CAP_SYS_ADMIN), as in CI and on a developer's machine with sudo.
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from typing import TypeVar

from sitl.errors import SitlError

T = TypeVar("T")

CLONE_NEWNET = 0x40000000
HOLD_TIMEOUT_S = 10.0

# Runs inside the new namespace: bring `lo` up with SIOCGIFFLAGS/SIOCSIFFLAGS (no dependency on
# iproute2), say "ready", then live until the parent closes stdin (or dies).
_HOLDER = r"""
import fcntl, socket, struct, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
req = struct.pack("16sH14x", b"lo", 0)
flags = struct.unpack("16sH14x", fcntl.ioctl(s, 0x8913, req))[1]
fcntl.ioctl(s, 0x8914, struct.pack("16sH14x", b"lo", flags | 1))
s.close()
print("ready", flush=True)
sys.stdin.read()
"""


class NamespaceError(SitlError):
    """The network namespace could not be created or joined."""


class LoopbackNamespace:
    """A network namespace with only an up `lo`. Use as a context manager."""

    def __init__(self) -> None:
        self._holder: subprocess.Popen[str] | None = None

    @property
    def pid(self) -> int:
        if self._holder is None:
            raise NamespaceError("the namespace is not open")
        return self._holder.pid

    @property
    def path(self) -> str:
        """The namespace's handle, ``/proc/PID/ns/net``, valid while it is open."""
        return f"/proc/{self.pid}/ns/net"

    def open(self) -> LoopbackNamespace:
        try:
            holder = subprocess.Popen(
                ["unshare", "--net", "--", sys.executable, "-c", _HOLDER],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        except OSError as exc:
            raise NamespaceError(f"cannot run unshare: {exc}") from exc
        self._holder = holder
        ready = _read_line(holder, HOLD_TIMEOUT_S)
        if ready != "ready":
            err = holder.stderr.read() if holder.poll() is not None and holder.stderr else ""
            self.close()
            raise NamespaceError("cannot create a network namespace (needs root): "
                                 + (err.strip().splitlines() or ["no answer"])[-1])
        return self

    def close(self) -> None:
        holder, self._holder = self._holder, None
        if holder is None:
            return
        try:
            if holder.stdin:
                holder.stdin.close()
            holder.wait(timeout=HOLD_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            holder.kill()
            holder.wait()
        finally:
            for stream in (holder.stdout, holder.stderr):
                if stream:
                    stream.close()

    def __enter__(self) -> LoopbackNamespace:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def command(self, argv: Sequence[str]) -> list[str]:
        """`argv` as a command line that runs inside this namespace."""
        return ["nsenter", f"--net={self.path}", "--", *argv]

    def call(self, fn: Callable[..., T], *args: object, **kwargs: object) -> T:
        """Run `fn(*args, **kwargs)` on a thread inside this namespace and return its result
        (sockets it opens stay in the namespace)."""
        box: dict[str, object] = {}

        def inside() -> None:
            try:
                join_namespace(self.path)
                box["value"] = fn(*args, **kwargs)
            except BaseException as exc:  # handed to the caller's thread below
                box["error"] = exc

        thread = threading.Thread(target=inside, name="netns-call", daemon=True)
        thread.start()
        thread.join()
        if "error" in box:
            raise box["error"]  # type: ignore[misc]
        return box["value"]  # type: ignore[return-value]


def join_namespace(path: str) -> None:
    """Move the calling thread into the network namespace at `path` (setns(2))."""
    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(path, os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise NamespaceError(f"cannot join {path}: {os.strerror(err)}")
    finally:
        os.close(fd)


def _read_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    """The first line `proc` prints, or "" after `timeout_s` or at its end."""
    box: list[str] = []
    reader = threading.Thread(target=lambda: box.append(proc.stdout.readline() if proc.stdout
                                                        else ""), daemon=True)
    reader.start()
    reader.join(timeout_s)
    return box[0].strip() if box else ""
