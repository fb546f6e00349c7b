"""A real warehouse server for the page tests and the pages benchmark.

`seed_warehouse(db_url, work_dir, ...)` migrates a database, registers a yard, adds an operator
token and a user, and stores flights; `running_server(app)` serves an ASGI app with uvicorn
on 127.0.0.1 (a free port) in a background thread. `yard_flights(n)` gives a realistic pair of
flights: stacks in blocks with aisles, then a second flight where some moved, some went missing,
some are new and some were read with low trust. Nothing here imports pytest.
"""

from __future__ import annotations

import contextlib
import random
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tests.warehouse.twins import Flight, direction, make_twin, yard_geojson

OPERATOR_PASSWORD = "correct horse battery"


@dataclass
class Seeded:
    db_url: str
    db: Any  # warehouse.db.Database
    yard_id: str
    token: str  # an operator's API token
    drone_token: str
    user: str
    password: str
    flight_ids: list[int] = field(default_factory=list)


def seed_warehouse(db_url: str, work_dir: Path, *, yard_id: str = "y1", yard_name: str = "North yard",
                   flights: list[Flight] | None = None, drone: str = "drone-1", user: str = "alice",
                   yard_size_m: tuple[float, float] = (120.0, 80.0)) -> Seeded:
    """A migrated database at `db_url` with one yard, an operator token, a user and `flights` stored."""
    from warehouse.auth import add_token, add_user
    from warehouse.db import Database, migrate
    from warehouse.ingest import store_twin
    from warehouse.yards import add_yard

    work_dir.mkdir(parents=True, exist_ok=True)
    migrate(db_url)
    db = Database(db_url)
    now = time.time()
    geo = yard_geojson(work_dir / f"yard-{yard_id.encode().hex()[:16]}.geojson", yard_name,
                       w_m=yard_size_m[0], h_m=yard_size_m[1])
    with db.write() as c:
        add_yard(c, yard_id, geo, now)
        token = add_token(c, "op", "operator", now)
        drone_token = add_token(c, drone, "drone", now)
        add_user(c, user, OPERATOR_PASSWORD, now)
    seeded = Seeded(db_url, db, yard_id, token, drone_token, user, OPERATOR_PASSWORD)
    for f in flights or []:
        seeded.flight_ids.append(store_twin(db, yard_id, make_twin(f), drone, time.time()).flight_id)
    return seeded


@contextlib.contextmanager
def running_server(app: Any) -> Iterator[str]:
    """Serve `app` with uvicorn on 127.0.0.1 (a free port) in a daemon thread; yields its base URL.

    uvicorn binds the port itself: handed a socket bound here instead (``sockets=[...]``), it
    answered each request ~40 ms late (measured: 44 ms against 1.8 ms for the same request),
    which is no server's real latency.
    """
    import uvicorn

    from tests.conftest import free_tcp_port

    port = free_tcp_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on",
                                           access_log=False))
    thread = threading.Thread(target=server.run, name="warehouse-uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("uvicorn did not start within 20 s")
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=15)


def make_app(seeded: Seeded) -> Any:
    from warehouse.api.app import Settings, create_app

    return create_app(Settings(db_url=seeded.db_url), db=seeded.db)


# ---------------------------------------------------------------- realistic data

def block_positions(n: int, *, prefix: str = "SB-", seed: int = 7) -> dict[str, tuple[float, float]]:
    """`n` stacks in blocks of two rows with aisles between them, clear of the building and dock
    of `yard_geojson`'s 120 × 80 m yard (origin at its centre)."""
    rng = random.Random(seed)
    out: dict[str, tuple[float, float]] = {}
    k = 0
    blocks = [(-52.0, -30.0), (-52.0, -4.0), (-52.0, 20.0), (-14.0, -30.0), (-14.0, -4.0), (-14.0, 20.0),
              (22.0, -30.0), (22.0, -4.0)]
    per_block = -(-n // len(blocks))
    for bx, by in blocks:
        cols = 14
        for i in range(per_block):
            if k >= n:
                break
            row, col = divmod(i, cols)
            x = bx + col * 2.3 + rng.uniform(-0.15, 0.15)
            y = by + row * 2.8 + rng.uniform(-0.15, 0.15)
            out[f"{prefix}{2400 + k:05d}"] = (round(x, 2), round(y, 2))
            k += 1
    return out


def neighbour_relations(positions: dict[str, tuple[float, float]], trust: dict[str, float], *, k: int = 3,
                        max_m: float = 3.6) -> list[dict[str, Any]]:
    """Twin relations between each stack and its `k` nearest neighbours within `max_m`, both ways,
    trusted as much as the less trusted of the two (what the scanner's trust graph looks like)."""
    ids = sorted(positions)
    out: list[dict[str, Any]] = []
    done: set[tuple[str, str]] = set()
    for a in ids:
        ax, ay = positions[a]
        near = sorted((((positions[b][0] - ax) ** 2 + (positions[b][1] - ay) ** 2) ** 0.5, b) for b in ids if b != a)
        for dist, b in near[:k]:
            if dist > max_m or (min(a, b), max(a, b)) in done:
                continue
            done.add((min(a, b), max(a, b)))
            t = round(max(0.3, min(trust.get(a, 4.0), trust.get(b, 4.0)) - 0.2), 2)
            bx, by = positions[b]
            for src, dst, dx, dy in ((a, b, bx - ax, by - ay), (b, a, ax - bx, ay - by)):
                out.append({"from": src, "to": dst, "direction": direction(dx, dy), "frame": "north-up", "trust": t,
                            "trust_raw": t, "observations": 3, "contradictions": 0, "misses": 0, "reciprocal": True,
                            "offset_m": [dx, dy], "offset_sigma_m": 0.03, "offset_observations": 3})
    return out


def yard_flights(n: int = 200, *, seed: int = 3, moved: int = 6, missing: int = 5, new: int = 4,
                 low_trust: int = 7, t0_s: float = 1_765_000_000.0) -> tuple[Flight, Flight]:
    """Two flights a day apart over `n` stacks: the second moves, misses, adds and doubts a few."""
    rng = random.Random(seed)
    pos = block_positions(n)
    trust1 = {pid: round(rng.uniform(3.2, 4.9), 2) for pid in pos}
    for pid in rng.sample(sorted(pos), max(0, low_trust // 2)):
        trust1[pid] = round(rng.uniform(1.2, 2.8), 2)
    first = Flight(dict(pos), t_s=t0_s, trust=trust1, extra={"relations": neighbour_relations(pos, trust1)})
    ids = sorted(pos)
    changed = rng.sample(ids, moved + missing)
    pos2 = dict(pos)
    for pid in changed[:moved]:
        x, y = pos2[pid]
        pos2[pid] = (round(x + rng.choice([-1, 1]) * rng.uniform(2.5, 6.0), 2),
                     round(y + rng.choice([-1, 1]) * rng.uniform(1.0, 4.0), 2))
    for pid in changed[moved:]:
        del pos2[pid]
    for i in range(new):
        pos2[f"SB-{9100 + i:05d}"] = (round(30.0 + i * 2.4, 2), round(26.0 + rng.uniform(-0.2, 0.2), 2))
    trust2 = {pid: round(min(5.0, trust1.get(pid, 3.6) + rng.uniform(-0.3, 0.4)), 2) for pid in pos2}
    for pid in rng.sample(sorted(pos2), low_trust):
        trust2[pid] = round(rng.uniform(0.6, 2.3), 2)
    second = Flight(pos2, t_s=t0_s + 86_400.0, trust=trust2,
                    extra={"relations": neighbour_relations(pos2, trust2)})
    return first, second


def add_yard_with(seeded: Seeded, work_dir: Path, yard_id: str, name: str, flights: list[Flight],
                  drone: str = "drone-1") -> list[int]:
    """Register another yard on `seeded`'s database and store `flights` in it."""
    from warehouse.ingest import store_twin
    from warehouse.yards import add_yard

    geo = yard_geojson(work_dir / f"yard-{yard_id.encode().hex()[:16]}.geojson", name)
    with seeded.db.write() as c:
        add_yard(c, yard_id, geo, time.time())
    return [store_twin(seeded.db, yard_id, make_twin(f), drone, time.time()).flight_id for f in flights]


T0_S = 1_765_000_000.0
DAY_S = 86_400.0


def two_flights(n: int = 40) -> tuple[Flight, Flight]:
    """A grid of `n` products (P00000…), then a flight a day later in which P00003 moved 3 m east,
    P00010 and P00011 are missing, N00001 is new (trust 1.5) and P00005 was read with low trust."""
    from tests.warehouse.twins import grid_positions

    pos = grid_positions(n)
    second = dict(pos)
    x, y = second["P00003"]
    second["P00003"] = (x + 3.0, y)
    del second["P00010"], second["P00011"]
    second["N00001"] = (10.0, 10.0)
    return Flight(pos, t_s=T0_S), Flight(second, t_s=T0_S + DAY_S, trust={"P00005": 1.0, "N00001": 1.5})


def clone_seeded(template: Seeded, db_url: str) -> Seeded:
    """`template`'s data at `db_url`: a copy of its SQLite file when both are SQLite files (fast),
    else `template` must be re-seeded by the caller (returns None then)."""
    import dataclasses
    import shutil

    from sqlalchemy.engine import make_url

    from warehouse.db import Database

    src, dst = make_url(template.db_url), make_url(db_url)
    if src.get_backend_name() != "sqlite" or dst.get_backend_name() != "sqlite":
        return None  # type: ignore[return-value]
    Path(dst.database).parent.mkdir(parents=True, exist_ok=True)
    for suffix in ("", "-wal", "-shm"):
        if Path(src.database + suffix).exists():
            shutil.copyfile(src.database + suffix, dst.database + suffix)
    return dataclasses.replace(template, db_url=db_url, db=Database(db_url), flight_ids=list(template.flight_ids))
