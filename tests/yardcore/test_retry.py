from __future__ import annotations

import asyncio

import pytest

from yardcore.retry import Backoff, retry, sleep_unless_stopped


@pytest.mark.parametrize(("backoff", "delays"), [
    (Backoff(1.0, 60.0), [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 60.0, 60.0]),
    (Backoff(0.5, 10.0), [0.5, 1.0, 2.0, 4.0, 8.0, 10.0, 10.0, 10.0]),
    (Backoff(1.0, 1.0, factor=1.0), [1.0] * 8),
])
def test_the_schedule_grows_and_caps(backoff: Backoff, delays: list[float]) -> None:
    assert [backoff.delay_s(n) for n in range(1, 9)] == delays
    assert backoff.delay_s(0) == 0.0
    assert backoff.delay_s(10_000) == backoff.max_s  # no overflow after days of failures


def test_a_schedule_that_shrinks_is_refused() -> None:
    with pytest.raises(ValueError):
        Backoff(5.0, 1.0)
    with pytest.raises(ValueError):
        Backoff(1.0, 5.0, factor=0.5)


async def test_retry_until_success_pausing_by_the_schedule(monkeypatch: pytest.MonkeyPatch) -> None:
    pauses: list[float] = []

    async def fake_sleep(s: float) -> None:
        pauses.append(s)

    monkeypatch.setattr(asyncio, "sleep", fake_sleep)
    calls, seen = [], []

    async def flaky() -> str:
        calls.append(1)
        if len(calls) < 3:
            raise TimeoutError(f"try {len(calls)}")
        return "ok"

    out = await retry(flaky, attempts=5, backoff=Backoff(1.0, 3.0), retry_on=(TimeoutError,),
                      on_retry=lambda n, e: seen.append((n, str(e))))
    assert out == "ok" and len(calls) == 3
    assert pauses == [1.0, 2.0] and seen == [(1, "try 1"), (2, "try 2")]


async def test_retry_gives_up_with_the_last_error_and_never_retries_others() -> None:
    fast = Backoff(0.0, 0.0)
    calls: list[int] = []

    async def always_times_out() -> None:
        calls.append(1)
        raise TimeoutError(f"try {len(calls)}")

    with pytest.raises(TimeoutError, match="try 3"):
        await retry(always_times_out, attempts=3, backoff=fast, retry_on=(TimeoutError,))
    assert len(calls) == 3

    async def refused() -> None:
        calls.append(1)
        raise PermissionError("no")

    calls.clear()
    with pytest.raises(PermissionError):
        await retry(refused, attempts=3, backoff=fast, retry_on=(TimeoutError,))
    assert len(calls) == 1


async def test_a_stop_cuts_the_pause_short() -> None:
    stop = asyncio.Event()
    assert await sleep_unless_stopped(stop, 0.01) is False
    asyncio.get_running_loop().call_later(0.01, stop.set)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    assert await sleep_unless_stopped(stop, 30.0) is True
    assert loop.time() - t0 < 5.0
