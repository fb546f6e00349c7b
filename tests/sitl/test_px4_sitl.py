"""The PX4 SITL helper without PX4: parameters, home, battery, binary lookup, the namespace."""

from __future__ import annotations

import os
import socket
import subprocess
from pathlib import Path

import pytest

from sitl.cli import main
from sitl.errors import SimulationError
from sitl.netns import LoopbackNamespace
from sitl.px4_sitl import (
    SHARED_PX4,
    Px4Config,
    battery_params,
    find_px4_binary,
    home_param,
    params_script,
)


@pytest.mark.parametrize(("deg", "text"), [(51.429551, "514295510"), (-73.757837, "-737578370"),
                                           (0.0, "0"), (47.3977, "473977000")])
def test_home_goes_to_sih_as_integer_degrees_e7(deg, text):
    assert home_param(deg) == text


def test_params_script_sets_numbers_and_starts_extra_links():
    text = params_script({"SIM_BAT_DRAIN": 600.0, "COM_LOW_BAT_ACT": 3}, (14601,))
    assert "param set SIM_BAT_DRAIN 600\n" in text and "param set COM_LOW_BAT_ACT 3\n" in text
    assert "mavlink start -u 15600 -r 4000000 -m onboard -o 14601" in text


@pytest.mark.parametrize("params", [{"bad name": 1}, {"SIM_BAT_DRAIN": "60; reboot"},
                                    {"SYS_X": True}, {"lower": 1.0}])
def test_params_script_refuses_what_is_not_a_parameter(params):
    with pytest.raises(SimulationError):
        params_script(params)


def test_battery_params_drain_the_pack_at_the_planned_power():
    p = battery_params(5.0, 100.0)  # 5 Wh at 100 W: 180 s
    assert p == {"SIM_BAT_DRAIN": 180.0, "SIM_BAT_MIN_PCT": 0.0}
    assert battery_params(5.0, 100.0, faster=2.0)["SIM_BAT_DRAIN"] == 90.0
    with pytest.raises(SimulationError):
        battery_params(0.0, 100.0)


def test_binary_from_the_environment_first(tmp_path):
    assert find_px4_binary({"PX4_SITL_BIN": str(tmp_path / "px4")}) == tmp_path / "px4"
    assert find_px4_binary({}) == (SHARED_PX4 if SHARED_PX4.is_file() else None)


@pytest.mark.parametrize("argv", [["px4", "--home", "95,1", "--", "true"],
                                  ["px4", "--home", "x", "--", "true"],
                                  ["px4", "--home", "1,1", "--param", "SIM_BAT_DRAIN", "--", "true"],
                                  ["px4", "--home", "1,1"]])
def test_px4_command_refuses_bad_input_with_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "yard-sitl: error:" in capsys.readouterr().err


root_only = pytest.mark.skipif(os.geteuid() != 0, reason="a network namespace needs root")


@root_only
def test_namespace_has_only_an_up_loopback_and_is_gone_afterwards():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as outside:
        outside.bind(("127.0.0.1", 0))
        port = outside.getsockname()[1]
        outside.settimeout(0.3)
        with LoopbackNamespace() as ns:
            links = subprocess.run(ns.command(["cat", "/proc/net/dev"]), capture_output=True,
                                   text=True, check=True).stdout
            names = {line.split(":")[0].strip() for line in links.splitlines()[2:]}
            assert names == {"lo"}

            def send_and_listen() -> bytes:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.bind(("127.0.0.1", 0))
                    s.sendto(b"ping", s.getsockname())  # lo is up: we hear ourselves
                    s.sendto(b"ping", ("127.0.0.1", port))  # never reaches the host's port
                    s.settimeout(1.0)
                    return s.recv(16)

            assert ns.call(send_and_listen) == b"ping"
            holder = ns.pid
            path = Path(ns.path)
            assert path.exists() and os.readlink(path) != os.readlink("/proc/self/ns/net")
        with pytest.raises(TimeoutError):
            outside.recv(16)
    assert not Path(f"/proc/{holder}").exists()


def test_relative_paths_are_made_absolute(tmp_path, monkeypatch):
    """PX4 runs in its rootfs: a relative work folder (`--out out/demo`) must still resolve."""
    monkeypatch.chdir(tmp_path)
    config = Px4Config(Path("bin/px4"), Path("out/demo/px4"), 51.4, 6.7)
    assert config.workdir == tmp_path / "out/demo/px4"
    assert config.binary == tmp_path / "bin/px4"
