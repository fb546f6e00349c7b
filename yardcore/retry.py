"""Retry with backoff: the one schedule every retrying loop uses.

`Backoff` is the schedule as a value: the delay after the n-th failure in a row is
`initial_s · factor^(n−1)`, capped at `max_s` (`factor` 1 gives a fixed pause). `retry` runs an
awaitable factory until it succeeds or the attempts run out; `sleep_unless_stopped` is the
pause of a long-running loop that must end promptly on shutdown.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import TypeVar

T = TypeVar("T")
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Backoff:
    """Delays between attempts: `initial_s`, growing by `factor` per failure, never above `max_s`."""

    initial_s: float
    max_s: float
    factor: float = 2.0

    def __post_init__(self) -> None:
        if not (0 <= self.initial_s <= self.max_s) or self.factor < 1:
            raise ValueError(f"backoff needs 0 <= initial_s <= max_s and factor >= 1, got {self}")

    def delay_s(self, failures: int) -> float:
        """The pause after `failures` failures in a row (1 for the first)."""
        if failures < 1:
            return 0.0
        # Capped in the exponent too, so a loop that fails for days never overflows a float.
        return min(self.initial_s * self.factor ** min(failures - 1, 64), self.max_s)


async def retry(attempt: Callable[[], Awaitable[T]], *, attempts: int, backoff: Backoff,
                retry_on: tuple[type[BaseException], ...],
                on_retry: Callable[[int, BaseException], None] | None = None) -> T:
    """`await attempt()` up to `attempts` times, pausing by `backoff` after each failure.

    Only exceptions in `retry_on` are retried; the last one propagates once the attempts run
    out, and any other exception propagates at once. `on_retry(failures, exc)` runs before each
    pause (to log or record it).
    """
    if attempts < 1:
        raise ValueError("attempts must be >= 1")
    for failures in range(1, attempts + 1):
        try:
            return await attempt()
        except retry_on as exc:
            if failures == attempts:
                raise
            if on_retry is not None:
                on_retry(failures, exc)
            await asyncio.sleep(backoff.delay_s(failures))
    raise AssertionError("unreachable")  # the loop returns or raises


async def sleep_unless_stopped(stop: asyncio.Event, delay_s: float) -> bool:
    """Pause `delay_s` seconds, or less if `stop` is set meanwhile; True if it was set."""
    try:
        async with asyncio.timeout(max(delay_s, 0.0)):
            await stop.wait()
    except TimeoutError:
        return False
    return True
