"""`yard-sitl demo`: the whole system as separate processes on loopback, like the real airframe.

Steps (each a real command; their output goes to ``OUT/logs/<step>.log``):

1. ``yard-sitl scenario`` — the synthetic yard's ground truth (products, tags, rings);
2. ``yard-plan plan`` — the sweep, its sorties and ``plan.json``;
3. ``yard-sitl vehicle`` — the simulated PX4 vehicle at the demo's speed factor, sending MAVLink
   to three loopback ports: the flight executor's, the scanner daemon's and the camera's;
4. ``yard-sitl stream`` — the live camera: follows the vehicle's pose over MAVLink and serves
   MJPEG over HTTP on 127.0.0.1;
5. ``yard-scan run`` — the onboard daemon, reading that stream and its own MAVLink link, keyed to
   the mission through the executor's ``flight-log.jsonl``;
6. ``yard-plan fly`` — flies every sortie with its recharges; the demo waits for it;
7. the daemon gets SIGTERM (it flushes the twin and exits 0), the camera and vehicle are
   stopped, and ``yard-sitl eval`` compares the twin with the ground truth and prints the
   paper-style table.

Beside them runs the warehouse (``yard-warehouse serve`` on an SQLite file ``OUT/warehouse.db``,
with the demo yard registered as ``demo`` and one drone and one operator token in
``OUT/*.token``): the daemon uploads its twin there after every sortie and at exit, as on a
real airframe, and the demo ends with the yard's state as the warehouse reports it.

Frame rate. Between two frames the ground must move less than a third of the footprint along
track, so the camera rate scales with the speed factor F:
``fps = F · speed_m_s / (footprint_h_m / 3)``. `choose_speed_factor` picks the largest F whose
rate the machine can render and scan (`max_fps`: measured before the flight by
`sitl.frame_budget`, unless ``--max-fps`` gives it), less what PX4 SIH itself takes when it is
the vehicle, unless ``--speed-factor`` forces one.

All ports are free ports on 127.0.0.1 chosen at start, so a demo never meets a real PX4 on
14540/14550 or another demo.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl.errors import DemoError
from sitl.frame_budget import UTILISATION, measure_frame_cost, plan_camera, sustainable_fps
from sitl.netns import LoopbackNamespace
from sitl.px4_sitl import Px4Config, Px4Sitl, battery_params
from yardcore.atomic_io import read_json
from yardcore.flight_log import FlightLogTail

log = logging.getLogger(__name__)

DEFAULT_YARD = Path("missions/demo-yard.geojson")
DEMO_YARD_ID = "demo"
WAREHOUSE_PORT = 8080  # when free; else any free port
DEFAULT_OUT = Path("out/demo")
FOOTPRINT_FRACTION = 1.0 / 3.0
STOP_TIMEOUT_S = 20.0
PX4_SPEED_FACTOR = 5.0  # what PX4 SIH keeps up with on 2 cores
# PX4 SIH's CPU per unit of speed factor, which the camera and scanner cannot have: 0.73 cores
# at 5× measured on the v1.15.4 SIH build of ../shared/px4-sitl (2 cores), rounded up.
PX4_CORES_PER_FACTOR = 0.15


@dataclass(frozen=True)
class DemoConfig:
    yard: Path = DEFAULT_YARD
    out: Path = DEFAULT_OUT
    products: int | None = None
    condition: str = "indoor"
    seed: int = 0
    speed_factor: float | None = None
    max_fps: float | None = None  # None: measured (sitl.frame_budget)
    battery_wh: float | None = None
    timeout_s: float = 1800.0
    extra_plan_args: tuple[str, ...] = ()
    px4: Path | None = None  # a PX4 SITL binary: fly PX4 SIH instead of the simulated vehicle


@dataclass(frozen=True)
class Ports:
    api_udp: int
    scanner_udp: int
    camera_udp: int
    stream_tcp: int

    @classmethod
    def free(cls) -> Ports:
        return cls(free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM),
                   free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM))


@dataclass
class DemoResult:
    out: Path
    wall_s: float
    speed_factor: float
    fps: float
    table_md: str
    metrics: dict[str, Any] = field(default_factory=dict)
    scanner_summary: dict[str, Any] = field(default_factory=dict)
    warehouse: dict[str, Any] = field(default_factory=dict)


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def required_fps(speed_factor: float, speed_m_s: float, footprint_h_m: float) -> float:
    """Frames per wall-clock second so the ground moves < a third of the footprint between frames."""
    return speed_factor * speed_m_s / (footprint_h_m * FOOTPRINT_FRACTION)


def choose_speed_factor(speed_m_s: float, footprint_h_m: float, max_fps: float, cap: float = 50.0,
                        vehicle_share_per_factor: float = 0.0) -> float:
    """The largest speed factor (≤ `cap`, ≥ 1) whose required frame rate fits in `max_fps`.

    `vehicle_share_per_factor`: the share of that frame budget the vehicle's own simulation
    takes per unit of speed factor (PX4 SIH's grows with it; ours is negligible), so that
    camera and scanner keep up with the vehicle beside them: F · speed / (footprint / 3) ≤
    max_fps · (1 − F · share).
    """
    per_factor_fps = speed_m_s / (footprint_h_m * FOOTPRINT_FRACTION)
    f = max_fps / (per_factor_fps + max_fps * vehicle_share_per_factor)
    return max(1.0, min(cap, math.floor(f * 10) / 10))


def command(tool: str, *args: str) -> list[str]:
    """argv for one of our console scripts, run from the same environment as this process."""
    script = Path(sys.executable).parent / tool
    if script.exists():
        return [str(script), *args]
    module = {"yard-plan": "planner.cli", "yard-scan": "scanner.cli", "yard-sitl": "sitl.cli",
              "yard-warehouse": "warehouse.cli"}[tool]
    return [sys.executable, "-m", module, *args]


class Process:
    """A child process with its output in a log file; stopped with SIGTERM, then SIGKILL."""

    def __init__(self, name: str, argv: list[str], log_dir: Path) -> None:
        self.name = name
        self.argv = argv
        self.log_path = log_dir / f"{name}.log"
        self.proc: asyncio.subprocess.Process | None = None
        self._log_file: Any = None

    async def start(self) -> Process:
        self._log_file = open(self.log_path, "wb")  # noqa: SIM115 — closed in stop()
        self._log_file.write((" ".join(self.argv) + "\n").encode())
        self._log_file.flush()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = await asyncio.create_subprocess_exec(
            *self.argv, stdin=asyncio.subprocess.DEVNULL, stdout=self._log_file, stderr=self._log_file, env=env)
        log.debug("started %s (pid %d)", self.name, self.proc.pid)
        return self

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.returncode is None

    async def wait(self, timeout_s: float) -> int:
        assert self.proc is not None
        async with asyncio.timeout(timeout_s):
            return await self.proc.wait()

    async def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
        """SIGTERM, wait up to `timeout_s`, then SIGKILL. Returns the exit code."""
        if self.proc is None:
            return None
        try:
            if self.proc.returncode is None:
                self.proc.send_signal(signal.SIGTERM)
                try:
                    async with asyncio.timeout(timeout_s):
                        await self.proc.wait()
                except TimeoutError:
                    log.warning("%s did not stop within %.0f s: killing it", self.name, timeout_s)
                    self.proc.kill()
                    await self.proc.wait()
            return self.proc.returncode
        finally:
            if self._log_file is not None:
                self._log_file.close()
                self._log_file = None

    def tail(self, lines: int = 5) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])


async def run_step(name: str, argv: list[str], log_dir: Path, timeout_s: float) -> str:
    """Run one command to completion; its log, or DemoError naming the step."""
    p = await Process(name, argv, log_dir).start()
    try:
        code = await p.wait(timeout_s)
    except TimeoutError:
        await p.stop(5.0)
        raise DemoError(f"step '{name}' did not finish within {timeout_s:.0f} s (log: {p.log_path})") from None
    await p.stop()
    if code != 0:
        raise DemoError(f"step '{name}' failed with exit code {code}: {p.tail(3)} (log: {p.log_path})")
    return p.log_path.read_text(encoding="utf-8", errors="replace")


async def wait_for_http(port: int, timeout_s: float, what: str = "the camera stream") -> None:
    """Until something accepts TCP connections on 127.0.0.1:`port`."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            async with asyncio.timeout(1.0):
                _, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()
            return
        except (OSError, TimeoutError):
            if time.monotonic() > deadline:
                raise DemoError(f"{what} did not come up on 127.0.0.1:{port} "
                                f"within {timeout_s:.0f} s") from None
            await asyncio.sleep(0.2)


def warehouse_port() -> int:
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", WAREHOUSE_PORT))
        return WAREHOUSE_PORT
    except OSError:
        return free_port(socket.SOCK_STREAM)


def write_secret(path: Path, text: str) -> None:
    """A token file only its owner can read."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text + "\n")


async def prepare_warehouse(out: Path, yard: Path, logs: Path) -> tuple[str, Path, Path]:
    """A fresh warehouse database with the demo yard and two tokens: (db URL, drone token file,
    operator token file)."""
    db_path = out / "warehouse.db"
    for suffix in ("", "-wal", "-shm"):
        Path(f"{db_path}{suffix}").unlink(missing_ok=True)
    url = f"sqlite:///{db_path.resolve()}"
    await run_step("warehouse-migrate", command("yard-warehouse", "migrate", "--db", url), logs, 120)
    await run_step("warehouse-yard", command("yard-warehouse", "yard", "add", str(yard), "--id", DEMO_YARD_ID,
                                             "--db", url), logs, 120)
    files = []
    for name, role in (("demo-drone", "drone"), ("demo-operator", "operator")):
        text = await run_step(f"warehouse-token-{role}", command("yard-warehouse", "token", "add", name, "--role",
                                                                role, "--db", url), logs, 120)
        token = next((line.strip() for line in text.splitlines() if line.startswith("ysw_")), None)
        if token is None:
            raise DemoError(f"yard-warehouse token add printed no token (log: {logs}/warehouse-token-{role}.log)")
        write_secret(out / f"{role}.token", token)
        files.append(out / f"{role}.token")
    return url, files[0], files[1]


def warehouse_report(base_url: str, operator_token_file: Path) -> dict[str, Any]:
    """The demo yard as the warehouse reports it: counts, flights and the last flight's changes."""
    import httpx

    headers = {"Authorization": f"Bearer {operator_token_file.read_text(encoding='utf-8').strip()}"}
    api = f"{base_url}/api/v1/yards/{DEMO_YARD_ID}"
    try:
        yard = httpx.get(api, headers=headers, timeout=10).raise_for_status().json()
        flights = httpx.get(f"{api}/flights", headers=headers, timeout=10).raise_for_status().json()["items"]
    except httpx.HTTPError as exc:
        raise DemoError(f"the warehouse did not answer: {exc}") from None
    return {"yard": yard, "flights": flights, "url": f"{base_url}/yards/{DEMO_YARD_ID}"}


def dock_of(plan: dict[str, Any]) -> tuple[float, float]:
    try:
        return float(plan["dock"]["lat"]), float(plan["dock"]["lon"])
    except (KeyError, TypeError, ValueError):
        raise DemoError("plan.json has no dock lat/lon") from None


async def follow_flight(flight_log: Path, fly: Process, total_waypoints: int, show: bool) -> None:
    """A progress bar over the flown waypoints, fed from flight-log.jsonl, until `fly` exits."""
    from tqdm import tqdm

    bar = tqdm(total=total_waypoints or None, unit="wp", desc="flight", disable=not show, file=sys.stderr)
    tail = FlightLogTail(flight_log)
    try:
        while fly.running:
            for ev in tail.read_new():
                kind = ev.get("event")
                if kind == "item_reached" and ev.get("waypoint") is not None:
                    bar.update(1)
                if kind in ("sortie_start", "rtl", "landing", "charge"):
                    bar.set_postfix_str(f"{kind} sortie {ev.get('sortie', '')}".strip())
            await asyncio.sleep(0.5)
    finally:
        bar.close()


async def camera_budget(config: DemoConfig, out: Path) -> float:
    """`config.max_fps`, or the frame rate this machine sustains for this scenario and plan."""
    if config.max_fps is not None:
        return config.max_fps

    log.info("measuring the frame budget")
    cost = await asyncio.to_thread(measure_frame_cost, out / "scenario.json", out / "plan.json",
                                   config.condition, config.seed)
    fps = sustainable_fps(cost)
    print(f"frame budget: {cost.describe()}; {fps:.1f} fps on {os.cpu_count()} cores")
    return fps


async def run_demo(config: DemoConfig, *, show_progress: bool = True,
                   namespace: LoopbackNamespace | None = None) -> DemoResult:
    """Run every step; returns the eval table. Raises DemoError naming the failing step.

    With `config.px4`, PX4 SIH is the vehicle, started in `namespace`: the loopback-only
    network namespace this coroutine runs in (see `run_demo_on_px4`), with every other step."""
    if config.px4 is not None and namespace is None:
        raise DemoError("a demo on PX4 runs inside a network namespace: use run_demo_on_px4")
    started = time.monotonic()
    out = config.out
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    for stale in ("twin.json", "flight-log.jsonl", "flight-state.json"):
        (out / stale).unlink(missing_ok=True)
    if not config.yard.is_file():
        raise DemoError(f"yard {config.yard} not found")
    environment = "indoor" if config.condition == "indoor" else "outdoor"
    scenario = out / "scenario.json"
    scenario_args = ["scenario", str(config.yard), "--environment", environment, "--seed", str(config.seed),
                     "-o", str(scenario)]
    if config.products is not None:
        scenario_args += ["--products", str(config.products)]
    log.info("1/6 scenario: %s", " ".join(scenario_args[1:]))
    print((await run_step("scenario", command("yard-sitl", *scenario_args), logs, 120)).splitlines()[-1])

    plan_args = ["plan", str(config.yard), "-o", str(out), *config.extra_plan_args]
    if config.battery_wh is not None:
        plan_args += ["--battery-wh", str(config.battery_wh)]
    log.info("2/6 plan")
    plan_log = await run_step("plan", command("yard-plan", *plan_args), logs, 300)
    print("\n".join(plan_log.splitlines()[1:]))
    plan = read_json(out / "plan.json", DemoError)
    speed_m_s, footprint_h_m, w_px, h_px = plan_camera(plan)
    px4_share = 0.0
    if config.px4 is not None and config.max_fps is None:
        px4_share = PX4_CORES_PER_FACTOR / (UTILISATION * (os.cpu_count() or 1))
    factor = config.speed_factor or choose_speed_factor(
        speed_m_s, footprint_h_m, await camera_budget(config, out),
        cap=PX4_SPEED_FACTOR if config.px4 is not None else 50.0,
        vehicle_share_per_factor=px4_share)
    fps = required_fps(factor, speed_m_s, footprint_h_m)
    lat, lon = dock_of(plan)
    ports = Ports.free()
    print(f"speed factor {factor:g}: camera at {fps:.1f} fps keeps the ground under "
          f"{speed_m_s * factor / fps:.2f} m/frame (footprint {footprint_h_m:.2f} m along track)")

    vehicle_args = ["vehicle", "--home", f"{lat:.8f},{lon:.8f}", "--speed-factor", f"{factor:g}",
                    "--seed", str(config.seed),
                    "--out", f"udpout://127.0.0.1:{ports.api_udp}",
                    "--out", f"udpout://127.0.0.1:{ports.scanner_udp}",
                    "--out", f"udpout://127.0.0.1:{ports.camera_udp}"]
    if config.battery_wh is not None:
        vehicle_args += ["--battery-wh", str(config.battery_wh)]
    stream_args = ["stream", str(scenario), "--size", f"{w_px}x{h_px}", "--condition", config.condition,
                   "--condition-seed", str(config.seed), "--mavlink", f"udpin:127.0.0.1:{ports.camera_udp}",
                   "--port", str(ports.stream_tcp), "--fps", f"{fps:.2f}", "--render-workers", "2"]
    children: list[Process] = []
    px4: Px4Sitl | None = None
    scan_summary: dict[str, Any] = {}
    warehouse: dict[str, Any] = {}
    db_url, drone_token, operator_token = await prepare_warehouse(out, config.yard, logs)
    wh_port = warehouse_port()
    wh_base = f"http://127.0.0.1:{wh_port}"
    try:
        log.info("warehouse on %s", wh_base)
        children.append(await Process("warehouse", command("yard-warehouse", "serve", "--db", db_url,
                                                           "--port", str(wh_port)), logs).start())
        await wait_for_http(wh_port, 60, "the warehouse")
        log.info("3/6 vehicle, 4/6 camera stream")
        if config.px4 is not None:
            assert namespace is not None
            px4 = await asyncio.to_thread(start_px4, config.px4, namespace, out, lat, lon, factor,
                                          ports)
            api_port = px4.api_port
            vehicle: Process | None = None
        else:
            vehicle = await Process("vehicle", command("yard-sitl", *vehicle_args), logs).start()
            children.append(vehicle)
            api_port = ports.api_udp
        stream = await Process("stream", command("yard-sitl", *stream_args), logs).start()
        children.append(stream)
        await wait_for_http(ports.stream_tcp, 60)
        scan_args = ["--source", f"http://127.0.0.1:{ports.stream_tcp}/stream.mjpg",
                     "--mavlink", f"udpin://127.0.0.1:{ports.scanner_udp}",
                     "--out", str(out / "twin.json"), "--flight-log", str(out / "flight-log.jsonl"),
                     "--upload", f"{wh_base}/api/v1/yards/{DEMO_YARD_ID}/twins", "--token-file", str(drone_token),
                     "--fresh", "--no-progress"]
        log.info("5/6 scanner daemon")
        scanner = await Process("scanner", command("yard-scan", "run", *scan_args), logs).start()
        children.append(scanner)
        log.info("6/6 flight")
        fly = await Process("fly", command("yard-plan", "fly", str(out), "--connect",
                                              f"udpin://127.0.0.1:{api_port}"), logs).start()
        children.append(fly)
        total_wp = sum(len(s.get("waypoints", [])) for s in plan.get("sorties", []))
        follow = asyncio.create_task(follow_flight(out / "flight-log.jsonl", fly, total_wp, show_progress))
        try:
            code = await fly.wait(config.timeout_s)
        except TimeoutError:
            raise DemoError(f"the flight did not finish within {config.timeout_s:.0f} s "
                            f"(log: {fly.log_path})") from None
        finally:
            await follow
        if code != 0:
            raise DemoError(f"step 'fly' failed with exit code {code}: {fly.tail(3)} (log: {fly.log_path})")
        if px4 is not None and not px4.running():
            raise DemoError(f"PX4 died during the flight (log: {px4.log_path})")
        for p in (scanner, stream, vehicle):
            if p is not None and not p.running:
                raise DemoError(f"the {p.name} process died during the flight: {p.tail(3)} (log: {p.log_path})")
        code = await scanner.stop(60.0)
        if code != 0:
            raise DemoError(f"the scanner daemon exited with {code} on SIGTERM: {scanner.tail(3)}")
        last = scanner.tail(1)
        with contextlib.suppress(ValueError):
            scan_summary = json.loads(last)
        warehouse = {**await asyncio.to_thread(warehouse_report, wh_base, operator_token), "db": db_url,
                     "port": wh_port, "operator_token_file": str(operator_token)}
    finally:
        for p in reversed(children):
            await p.stop()
        if px4 is not None:
            await asyncio.to_thread(px4.stop)
    eval_stem = out / "eval"
    log.info("eval")
    await run_step("eval", command("yard-sitl", "eval", str(out / "twin.json"), str(scenario),
                                   "-o", str(eval_stem)), logs, 120)
    table = (eval_stem.with_suffix(".md")).read_text(encoding="utf-8")
    metrics = read_json(eval_stem.with_suffix(".json"), DemoError)
    return DemoResult(out=out, wall_s=time.monotonic() - started, speed_factor=factor, fps=fps,
                      table_md=table, metrics=metrics, scanner_summary=scan_summary, warehouse=warehouse)


def start_px4(binary: Path, namespace: LoopbackNamespace, out: Path, lat: float, lon: float,
              factor: float, ports: Ports) -> Px4Sitl:
    """PX4 SIH at the dock in `namespace`, its battery draining as the plan's energy model
    expects, with one extra MAVLink link each for the scanner daemon and the camera."""
    from planner.plan_io import read_plan
    from yardcore.energy import power_w

    plan = read_plan(out / "plan.json")
    params = battery_params(plan.battery.capacity_wh, power_w(plan.energy, plan.speed_m_s))
    px4 = Px4Sitl(Px4Config(binary, out / "px4", lat, lon, factor, params,
                            extra_links=(ports.scanner_udp, ports.camera_udp)), namespace)
    return px4.start()


def run_demo_on_px4(config: DemoConfig, *, show_progress: bool = True) -> DemoResult:
    """`run_demo` with PX4 SIH as the vehicle, every step inside one loopback-only network
    namespace that ends with the demo (the warehouse's file stays, for serving it afterwards
    outside the namespace)."""
    with LoopbackNamespace() as namespace:
        return namespace.call(asyncio.run, run_demo(config, show_progress=show_progress,
                                                    namespace=namespace))
