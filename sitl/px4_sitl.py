"""PX4 SITL (SIH quadrotor, no external simulator) in a loopback-only network namespace.

The one way this project starts a real PX4: every PX4 test and ``yard-sitl demo --px4`` go
through `Px4Sitl`. It creates a `LoopbackNamespace`, starts PX4 inside it and ends both
afterwards: PX4 by its pid (SIGTERM, then SIGKILL), the namespace with its holder. Clients that
talk to PX4 run in the same namespace: `command` wraps a command line, `call` opens sockets of
this process there.

PX4 facts this module relies on (v1.15, ``px4_sitl_default``):

- ``px4 -i N -d ETC -w ROOTFS -s etc/init.d-posix/rcS`` with ``PX4_SIMULATOR=sihsim`` and
  ``PX4_SIM_MODEL=sihsim_quadx`` is how PX4's own ``sitl_multiple_run.sh`` starts SIH.
- The home position reaches SIH only as ``PX4_HOME_LAT`` / ``PX4_HOME_LON``, integers in degrees
  × 1e7 (``param set SIH_LOC_LAT0``); a float in degrees silently puts the vehicle near 0/0.
- The start script sources the first ``px4-rc.params`` on its PATH before the modules start,
  and PX4 finds its ``px4-*`` commands beside the binary it was started as. So every run gets
  its own folder of links to the binary, with the run's parameters in ``px4-rc.params``.
- One PX4 per instance number per machine, whatever the namespace (``/tmp/px4_lock-N``); the
  instance moves the ports: PX4's API/offboard link sends to udp 14540+N, its GCS link to 14550.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import shutil
import signal
import subprocess
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from sitl.errors import SimulationError
from sitl.netns import LoopbackNamespace

log = logging.getLogger(__name__)
T = TypeVar("T")

REPO = Path(__file__).resolve().parents[1]
SHARED_PX4 = REPO.parent / "shared" / "px4-sitl" / "bin" / "px4"
START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0
MAX_INSTANCES = 10
GCS_CLIENT_PORT = 14550
EXTRA_LINK_LOCAL_PORT = 15600  # PX4's own end of the extra links, inside its namespace
_STARTED = "Startup script returned successfully"
_BUSY = re.compile(r"PX4 server already running for instance")
_PARAM_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")


def find_px4_binary(environ: Mapping[str, str] | None = None) -> Path | None:
    """The PX4 SITL binary to use: ``PX4_SITL_BIN`` if set, else the shared build beside the
    repository (``../shared/px4-sitl/bin/px4``) if it exists, else None."""
    env = os.environ if environ is None else environ
    named = env.get("PX4_SITL_BIN")
    if named:
        return Path(named).expanduser()
    return SHARED_PX4 if SHARED_PX4.is_file() else None


@dataclass(frozen=True)
class Px4Config:
    """How to start one PX4 SITL (SIH)."""

    binary: Path
    workdir: Path  # writable; holds the run's rootfs, links and px4.log
    home_lat_deg: float
    home_lon_deg: float
    speed_factor: float = 5.0
    # Set by the start script before the modules start (SIM_BAT_DRAIN, COM_* …).
    params: Mapping[str, float | int] = field(default_factory=dict)
    # More MAVLink links, one per udp port a client listens on (the scanner daemon, the camera):
    # PX4's own "onboard" stream set, sent to 127.0.0.1:PORT.
    extra_links: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        # PX4 starts in its rootfs, so every path it is given must not depend on the caller's
        # working directory.
        object.__setattr__(self, "workdir", Path(self.workdir).absolute())
        object.__setattr__(self, "binary", Path(self.binary).absolute())


def battery_params(capacity_wh: float, cruise_power_w: float, faster: float = 1.0
                   ) -> dict[str, float]:
    """SIH battery parameters for a pack that empties `faster` times as fast as the plan's
    energy model expects while cruising: PX4's simulated battery drains linearly in time while
    armed, over SIM_BAT_DRAIN seconds, down to SIM_BAT_MIN_PCT (here 0, so that PX4's own
    low-battery failsafe stays possible)."""
    if capacity_wh <= 0 or cruise_power_w <= 0 or faster <= 0:
        raise SimulationError("battery capacity, cruise power and drain factor must be positive")
    return {"SIM_BAT_DRAIN": round(capacity_wh * 3600.0 / cruise_power_w / faster, 1),
            "SIM_BAT_MIN_PCT": 0.0}


def home_param(deg: float) -> str:
    """A latitude or longitude as SIH takes it: an integer in degrees × 1e7."""
    return str(round(deg * 1e7))


def params_script(params: Mapping[str, float | int], extra_links: Sequence[int] = ()) -> str:
    """The ``px4-rc.params`` text that sets `params` (names checked, values numeric) and
    starts one onboard MAVLink link to each port of `extra_links`."""
    lines = ["#!/bin/sh", "# written by yardscan for this run"]
    for k, port in enumerate(extra_links):
        if not 0 < port < 65536:
            raise SimulationError(f"not a udp port: {port}")
        lines.append(f"mavlink start -u {EXTRA_LINK_LOCAL_PORT + k} -r 4000000 -m onboard "
                     f"-o {port}")
    for name, value in params.items():
        if not _PARAM_NAME.match(name):
            raise SimulationError(f"not a PX4 parameter name: {name!r}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SimulationError(f"PX4 parameter {name} needs a number, got {value!r}")
        lines.append(f"param set {name} {value:g}" if isinstance(value, float)
                     else f"param set {name} {value:d}")
    return "\n".join(lines) + "\n"


class Px4Sitl:
    """One PX4 SITL process in a network namespace of its own. Use as a context manager."""

    def __init__(self, config: Px4Config, namespace: LoopbackNamespace | None = None) -> None:
        """With `namespace`, PX4 runs in that (open) namespace, which the caller owns;
        otherwise in a new one of its own."""
        self.config = config
        self._owns_namespace = namespace is None
        self.namespace = namespace or LoopbackNamespace()
        self.instance: int | None = None
        self._proc: subprocess.Popen[bytes] | None = None

    # -- where clients connect ------------------------------------------------------------

    @property
    def api_port(self) -> int:
        """The udp port PX4's API/offboard link sends to (MAVSDK: ``udpin://127.0.0.1:PORT``)."""
        return 14540 + self._instance()

    @property
    def gcs_port(self) -> int:
        """The udp port PX4's GCS link sends to."""
        return GCS_CLIENT_PORT

    @property
    def pid(self) -> int:
        if self._proc is None:
            raise SimulationError("PX4 is not running")
        return self._proc.pid

    @property
    def log_path(self) -> Path:
        return self.config.workdir / "px4.log"

    def command(self, argv: Sequence[str]) -> list[str]:
        """`argv` as a command line that runs in PX4's namespace."""
        return self.namespace.command(argv)

    def call(self, fn: Callable[..., T], *args: object, **kwargs: object) -> T:
        """`fn(*args, **kwargs)` on a thread in PX4's namespace (for opening sockets)."""
        return self.namespace.call(fn, *args, **kwargs)

    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    # -- life cycle -------------------------------------------------------------------------

    def start(self) -> Px4Sitl:
        binary = self.config.binary
        if not binary.is_file():
            raise SimulationError(f"PX4 SITL binary not found: {binary}")
        etc = binary.resolve().parent.parent / "etc"
        if not (etc / "init.d-posix" / "rcS").is_file():
            raise SimulationError(f"{binary}: no etc/init.d-posix/rcS beside its bin/ folder")
        self.config.workdir.mkdir(parents=True, exist_ok=True)
        if self._owns_namespace:
            self.namespace.open()
        try:
            for instance in range(MAX_INSTANCES):
                if self._start_instance(binary, etc, instance):
                    self.instance = instance
                    log.info("PX4 SITL instance %d up (pid %d, namespace of pid %d)",
                             instance, self.pid, self.namespace.pid)
                    return self
            raise SimulationError(f"every PX4 instance 0..{MAX_INSTANCES - 1} is in use")
        except BaseException:
            self.stop()
            raise

    def _start_instance(self, binary: Path, etc: Path, instance: int) -> bool:
        """Start PX4 as `instance`; False if that instance is taken on this machine."""
        run = self.config.workdir / f"instance-{instance}"
        shutil.rmtree(run, ignore_errors=True)
        rootfs, bindir = run / "rootfs", run / "bin"
        rootfs.mkdir(parents=True)
        _lay_out_commands(binary, bindir)
        (bindir / "px4-rc.params").write_text(
            params_script(self.config.params, self.config.extra_links))
        env = {**os.environ,
               "PATH": f"{bindir}:{os.environ.get('PATH', '/usr/bin:/bin')}",
               "PX4_SIMULATOR": "sihsim", "PX4_SIM_MODEL": "sihsim_quadx",
               "PX4_HOME_LAT": home_param(self.config.home_lat_deg),
               "PX4_HOME_LON": home_param(self.config.home_lon_deg),
               "PX4_SIM_SPEED_FACTOR": f"{self.config.speed_factor:g}"}
        argv = [str(bindir / "px4"), "-i", str(instance), "-d", str(etc), "-w", str(rootfs),
                "-s", "etc/init.d-posix/rcS"]
        with open(self.log_path, "ab") as out:
            out.write(f"--- instance {instance}: {' '.join(argv)}\n".encode())
            out.flush()
            # A session of its own, so that a Ctrl-C meant for the caller reaches PX4 only
            # through `stop`; nsenter execs PX4, so the pid is PX4's own.
            self._proc = subprocess.Popen(self.command(argv), stdin=subprocess.DEVNULL,
                                          stdout=out, stderr=subprocess.STDOUT, cwd=rootfs,
                                          env=env, start_new_session=True)
        start = self.log_path.stat().st_size
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            text = _read_from(self.log_path, start)
            if _BUSY.search(text):
                self._end_process()
                return False
            if _STARTED in text:
                return True
            if self._proc.poll() is not None:
                raise SimulationError(f"PX4 exited ({self._proc.returncode}) while starting; "
                                      f"see {self.log_path}")
            time.sleep(0.1)
        raise SimulationError(f"PX4 did not finish its start script in {START_TIMEOUT_S:g} s; "
                              f"see {self.log_path}")

    def stop(self) -> None:
        """End PX4 (by its pid) and the namespace; safe to call more than once."""
        try:
            self._end_process()
        finally:
            if self._owns_namespace:
                self.namespace.close()

    def _end_process(self) -> None:
        proc, self._proc = self._proc, None
        if proc is None or proc.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait()

    def _instance(self) -> int:
        if self.instance is None:
            raise SimulationError("PX4 is not running")
        return self.instance

    def __enter__(self) -> Px4Sitl:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


@contextlib.contextmanager
def px4_sitl(config: Px4Config) -> Iterator[Px4Sitl]:
    """Start PX4 for the block; stop it and its namespace afterwards, whatever happens."""
    px4 = Px4Sitl(config)
    with px4:
        yield px4


def _lay_out_commands(binary: Path, bindir: Path) -> None:
    """Links named ``px4-MODULE`` to `binary` in `bindir` (PX4 runs its shell commands
    through them), and the alias script that names them."""
    bindir.mkdir(parents=True)
    src = binary.resolve().parent
    alias = src / "px4-alias.sh"
    if not alias.is_file():
        raise SimulationError(f"{binary}: no px4-alias.sh beside it")
    (bindir / "px4").symlink_to(binary.resolve())
    shutil.copyfile(alias, bindir / "px4-alias.sh")
    for module in re.findall(r"^alias (\w+)='px4-", alias.read_text(), flags=re.M):
        (bindir / f"px4-{module}").symlink_to(binary.resolve())


def _read_from(path: Path, offset: int) -> str:
    with open(path, "rb") as f:
        f.seek(offset)
        return f.read().decode(errors="replace")
