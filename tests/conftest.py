"""Fixtures shared by every test package."""

from __future__ import annotations

import os
import socket

import pytest

# Flights against the wall clock: a simulated vehicle at 40x or PX4 SIH at 5x beside a real-time
# executor, camera and scanner. They need the machine's cores to themselves, so `make test` runs
# them after the rest, one at a time (the rest runs on every core).
SERIAL_DIRS = ("tests/integration/", "tests/px4/")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid.replace(os.sep, "/").startswith(SERIAL_DIRS):
            item.add_marker(pytest.mark.serial)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing is listening on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def udp_port() -> int:
    return free_udp_port()


@pytest.fixture
def tcp_port() -> int:
    return free_tcp_port()
