"""`yard-sitl vehicle` as a process: bad input, telemetry on its links, the track log, clean SIGTERM."""

from __future__ import annotations

import asyncio
import csv
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.cli import main
from sitl.vehicle import Px4Mode
from tests.conftest import free_udp_port

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("argv", [
    ["vehicle", "--out", "udpout://10.1.2.3:14540"],
    ["vehicle", "--out", "tcp://127.0.0.1:5760"],
    ["vehicle", "--speed-factor", "0"],
    ["vehicle", "--battery-start", "1.5"],
    ["vehicle", "--hover-w", "-3"],
    ["vehicle", "--home", "95,8"],
])
def test_bad_options_exit_2_with_one_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("yard-sitl: error: ")


def test_unparseable_home_is_an_argparse_error() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["vehicle", "--home", "north,east"])
    assert exc.value.code == 2


async def test_process_serves_telemetry_writes_the_track_and_stops_on_sigterm(listen: Any, tmp_path: Path) -> None:
    api, scanner = free_udp_port(), free_udp_port()
    track = tmp_path / "track.csv"
    listener = await listen(scanner)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sitl.cli", "vehicle", "--speed-factor", "50", "--warmup-s", "1",
        "--home", "51.43,6.76,30", "--out", f"udpout://127.0.0.1:{api}", "--out", f"udpout://127.0.0.1:{scanner}",
        "--log-track", str(track), cwd=ROOT, env=env, stderr=subprocess.PIPE)
    try:
        hb = await listener.wait_for(lambda m: m.get_type() == "HEARTBEAT", 15)
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert Px4Mode.from_custom_mode(hb.custom_mode) is Px4Mode.AUTO_LOITER
        gpi = await listener.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT", 10)
        assert gpi.lat == pytest.approx(51.43e7, abs=2) and gpi.alt == 30_000
        await listener.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.time_boot_ms > 5000, 10)
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
        async with asyncio.timeout(15):
            _, stderr = await proc.communicate()
    assert proc.returncode == 0, stderr.decode()
    log_lines = stderr.decode().splitlines()
    assert any("warming-up" in line for line in log_lines)
    assert any("disarmed AUTO.LOITER ON_GROUND" in line and "warming-up" not in line for line in log_lines)
    assert not any("Traceback" in line for line in log_lines)
    with track.open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["time_s", "lat_deg", "lon_deg", "alt_m", "relative_alt_m", "heading_deg", "mode",
                             "armed", "mission_seq"]
    times = [float(r["time_s"]) for r in rows]
    assert times == sorted(times) and times[-1] >= 5.0
    assert all(b - a == pytest.approx(0.1, abs=0.021) for a, b in zip(times, times[1:]))
    assert float(rows[0]["lat_deg"]) == pytest.approx(51.43, abs=1e-7)


async def test_jsonl_track_in_process(tmp_path: Path, start_vehicle: Any) -> None:
    import json

    path = tmp_path / "track.jsonl"
    lb = await start_vehicle(log_track=path)
    await lb.vehicle.wait_until(lambda s: s.sim_time_s > 4.0, timeout_s=10)
    await lb.vehicle.stop()
    records = [json.loads(line) for line in path.read_text().splitlines()]
    assert len(records) >= 25
    assert set(records[0]) == {"time_s", "lat_deg", "lon_deg", "alt_m", "relative_alt_m", "heading_deg", "mode",
                               "armed", "mission_seq"}
    assert len(lb.vehicle.track) == len(records)
