"""Warehouse benchmark: ingest, reads at scale and concurrent uploads, on SQLite and PostgreSQL.

For each database (an SQLite file in a temp dir; a throw-away PostgreSQL server from
tests/warehouse/pg.py, skipped with the reason when its binaries are missing) the real app
(`warehouse.api.app.create_app`) is served by uvicorn on 127.0.0.1 in a thread
(tests/warehouse/pages_fixtures.py `running_server`) and driven with httpx over loopback HTTP:

1. Ingest — twins of 1,000 products and ~4,000 relations (tests/warehouse/twins.py,
   ``relations_k=2``), each a new flight (later t_s, positions jittered by ~1 cm, a few
   products moved 2 m): ``POST /api/v1/yards/{id}/twins`` end to end (body upload, JSON
   parse, schema check, storage), median and max; then, on another yard, the same twins'
   storage alone (`store_twin`) and `validate_twin` and `json.loads` alone. The handler's own
   json.loads / validate_twin / store_twin are timed inside the server too (wrapped for the
   run), and the process's cyclic-GC pauses are summed per upload. Target: end to end ≤ 0.5 s
   on SQLite.
2. Reads at scale — a yard of 10,000 products with 50 flights of history (``relations_k=1``).
   By default the first flight and the last few are stored by `store_twin` (real merges, and
   their storage time is reported); the flights in between are cloned with set-based SQL
   (``INSERT … SELECT`` of the first flight's sightings, shifted in time, plus their
   ``flights`` rows): 50 real 10k-product stores take ~3 s each, which would blow the run's
   budget. ``--history real`` stores all 50 with `store_twin`. Then over HTTP: a cursor walk
   over every page of ``GET …/products?limit=50``, ≥ 200 random pages (cursors from the walk,
   some with status / min_trust / q filters), and ≥ 200 ``GET …/products/{pid}`` of random
   products (each with 50 history rows). PostgreSQL gets VACUUM (ANALYZE) before the reads
   (autovacuum would run in the middle of them otherwise); SQLite is left as the app leaves
   it. Then the yard's current relations are bulk-raised to the real daemon's density (~16 per
   product) and product histories are measured again. Target: p95 ≤ 20 ms each.
3. Concurrency — 20 distinct twins of 200 products (each in its own area of the yard, with its
   own seen area, half of them to a second yard), each POSTed twice (the daemon's outbox
   retries), all 40 requests in flight at once from httpx.AsyncClient. Then, through the API:
   exactly 20 flights, both answers of each twin name the same flight, every flight has its 200
   products with that flight as their last sighting; and a direct count of the sightings rows.
   Baseline: the same 40 requests one after the other to two fresh yards.
4. A twin from the real scanner daemon (``--twin``, else out/demo/twin.json from `make demo`,
   else any out/**/twin.json, else one made on the spot by the real daemon on a synthetic
   sweep, benchmarks/daemon_soak.py's helpers), posted to missions/demo-yard.geojson
   registered as a yard.

Client and server share one process (and its GIL): request bodies are encoded before the
clock starts, so the client's share is small but not zero. Responses are gzipped above 2 KiB
(httpx asks for it, as browsers do). Results: a table on stdout and
benchmarks/results/warehouse_bench.md (``--results``).

    .venv/bin/python benchmarks/warehouse_bench.py [--db sqlite|postgresql|both] [--quick]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import cProfile
import gc
import io
import json
import math
import pstats
import random
import sqlite3
import statistics
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import httpx
import numpy as np
import sqlalchemy as sa
from tqdm import tqdm as _tqdm

from benchmarks.results_io import header, load_average, results_path, write_results
from scanner.twin_io import validate_twin
from tests.warehouse.pages_fixtures import running_server
from tests.warehouse.pg import reason_postgres_missing, running_postgres
from tests.warehouse.twins import Flight, grid_positions, make_twin, yard_geojson
from warehouse.api.app import Settings, create_app
from warehouse.auth import add_token
from warehouse.db import Database, migrate
from warehouse.ingest import store_twin
from warehouse.tables import flights, products, relations, sightings
from warehouse.yards import add_yard

DEMO_YARD = ROOT / "missions" / "demo-yard.geojson"
RESULTS = results_path("warehouse_bench")
T0_S = 1_765_000_000.0
DAY_S = 86400.0
INGEST_TARGET_S = 0.5
READ_TARGET_MS = 20.0
API = "/api/v1/yards"
LOAD: dict[str, tuple[float, float, float]] = {}


def tqdm(*args: Any, **kw: Any) -> Any:
    """Progress bars on a terminal only (tqdm's disable=None), gone when done."""
    kw.setdefault("leave", False)
    return _tqdm(*args, disable=None, **kw)


@dataclass(frozen=True)
class Conf:
    ingest_twins: int = 5
    ingest_products: int = 1000
    ingest_relations_k: int = 2
    read_products: int = 10_000
    read_flights: int = 50
    read_real_flights: int = 5  # stored by store_twin (the first and the last ones); the rest cloned
    read_requests: int = 200
    conc_twins: int = 20
    conc_products: int = 200
    demo_repeats: int = 3
    dense_relations_per_product: int = 16  # the daemon's density: ~17,000 relations per 1,000 products
    dense_requests: int = 100
    profile: bool = True


QUICK = Conf(ingest_twins=2, read_products=2000, read_flights=10, read_real_flights=3, read_requests=60,
             demo_repeats=1, dense_requests=40, profile=False)


# ---------------------------------------------------------------- small helpers

def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=float), q)) if values else math.nan


def stats_ms(values_s: list[float]) -> dict[str, float]:
    ms = [1000.0 * v for v in values_s]
    return {"n": len(ms), "p50": pct(ms, 50), "p95": pct(ms, 95), "max": max(ms) if ms else math.nan}


def body_of(twin: dict[str, Any]) -> bytes:
    return json.dumps(twin, separators=(",", ":"), ensure_ascii=False).encode("utf-8")


def moved_positions(base: dict[str, tuple[float, float]], rng: random.Random, *, moved: int = 5,
                    move_m: float = 2.0) -> dict[str, tuple[float, float]]:
    """`base` with `moved` products `move_m` away in random directions."""
    out = dict(base)
    for pid in rng.sample(sorted(base), min(moved, len(base))):
        x, y = out[pid]
        a = rng.uniform(0, 2 * math.pi)
        out[pid] = (x + move_m * math.cos(a), y + move_m * math.sin(a))
    return out


def jitter(twin: dict[str, Any], rng: random.Random, sigma_m: float = 0.01) -> dict[str, Any]:
    """`twin` with every product's position jittered by ~`sigma_m` (in place; returned).

    Done on the finished twin rather than on make_twin's positions: make_twin pairs grid
    neighbours by sorting positions by (y, x), so jittering y would reshuffle every row's pairs
    and make each flight see a new set of relations, which no real yard does."""
    for p in twin["products"]:
        dx, dy = rng.gauss(0, sigma_m), rng.gauss(0, sigma_m)
        pos = p["position"]
        dlat = dy / 111_320.0
        dlon = dx / (111_320.0 * math.cos(math.radians(pos["lat"])))
        pos["lat"] += dlat
        pos["lon"] += dlon
        pos["x_m"] += dx
        pos["y_m"] += dy
        if p.get("geo"):
            p["geo"]["lat"] += dlat
            p["geo"]["lon"] += dlon
    return twin


@dataclass
class Env:
    kind: str
    url: str
    db: Database
    base: str
    drone: str
    operator: str
    tmp: Path
    version: str
    http: httpx.Client = field(init=False)

    def __post_init__(self) -> None:
        self.http = httpx.Client(base_url=self.base, timeout=120.0, trust_env=False)

    def auth(self, role: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.drone if role == 'drone' else self.operator}"}

    def post_twin(self, yard_id: str, body: bytes) -> tuple[float, httpx.Response]:
        headers = {**self.auth("drone"), "Content-Type": "application/json"}
        t0 = time.perf_counter()
        r = self.http.post(f"{API}/{yard_id}/twins", content=body, headers=headers)
        return time.perf_counter() - t0, r

    def get(self, path: str, params: dict[str, Any] | None = None) -> tuple[float, httpx.Response]:
        t0 = time.perf_counter()
        r = self.http.get(path, params=params, headers=self.auth("operator"))
        return time.perf_counter() - t0, r

    def add_yard(self, yard_id: str, path: Path | None = None, **kw: float) -> None:
        path = path or yard_geojson(self.tmp / f"{yard_id}.geojson", name=yard_id, **kw)
        with self.db.write() as conn:
            add_yard(conn, yard_id, path, time.time())


@contextlib.contextmanager
def environment(kind: str, tmp: Path) -> Iterator[Env]:
    """A migrated database of `kind`, tokens, and the app served on 127.0.0.1."""
    with contextlib.ExitStack() as stack:
        if kind == "sqlite":
            url = f"sqlite:///{tmp}/warehouse.db"
            version = f"SQLite {sqlite3.sqlite_version}"
        else:
            url = stack.enter_context(running_postgres(tmp / "pg"))
        migrate(url)
        db = Database(url)
        stack.callback(db.close)
        if kind == "postgresql":
            with db.read() as conn:
                version = "PostgreSQL " + conn.exec_driver_sql("SHOW server_version").scalar_one()
        now = time.time()
        with db.write() as conn:
            drone = add_token(conn, "bench-drone", "drone", now)
            operator = add_token(conn, "bench-operator", "operator", now)
        app = create_app(Settings(db_url=url, max_upload_bytes=64 * 2**20), db=db)
        base_url = stack.enter_context(running_server(app))
        env = Env(kind, url, db, base_url, drone, operator, tmp, version)
        stack.callback(env.http.close)
        # Warm-up: imports, the compiled schema, the first connections.
        env.add_yard("warm")
        _, r = env.post_twin("warm", body_of(make_twin(Flight(grid_positions(10), relations_k=1))))
        r.raise_for_status()
        env.get(f"{API}/warm/products")[1].raise_for_status()
        yield env


# ---------------------------------------------------------------- 1. ingest

def ingest_bodies(conf: Conf, seed: int = 1) -> tuple[list[bytes], int, int]:
    """The ingest twins as JSON bodies, and their product and relation counts. Only the bytes
    are kept: a few parsed twins held by the benchmark would add ~10,000 tracked objects each
    to every full garbage collection the server runs, and make its uploads look slower."""
    rng = random.Random(seed)
    base = grid_positions(conf.ingest_products)
    bodies, n_products, n_relations = [], 0, 0
    for k in range(conf.ingest_twins):
        twin = jitter(make_twin(Flight(moved_positions(base, rng), t_s=T0_S + k * 3600.0,
                                       relations_k=conf.ingest_relations_k)), rng)
        n_products, n_relations = len(twin["products"]), len(twin["relations"])
        bodies.append(body_of(twin))
    return bodies, n_products, n_relations


def bench_ingest(env: Env, conf: Conf, bodies: list[bytes], n_products: int, n_relations: int) -> dict[str, Any]:
    env.add_yard("ingest-http")
    env.add_yard("ingest-direct")
    gc.collect()
    e2e, statuses, gc_full, gc_all = [], Counter(), [], []
    with server_timers() as inside, gc_pauses() as pauses:
        for body in tqdm(bodies, desc=f"{env.kind}: ingest over HTTP"):
            pauses.clear()
            s, r = env.post_twin("ingest-http", body)
            statuses[r.status_code] += 1
            if r.status_code != 201:
                raise RuntimeError(f"upload answered {r.status_code}: {r.text[:300]}")
            e2e.append(s)
            gc_full.append(sum(d for g, d in pauses if g == 2))
            gc_all.append(sum(d for _, d in pauses))
    if not all(len(v) == len(e2e) for v in inside.values()):
        raise RuntimeError(f"server-side timers saw {({k: len(v) for k, v in inside.items()})} for {len(e2e)} uploads")
    rest = [e - sum(inside[k][i] for k in inside) for i, e in enumerate(e2e)]
    loads, valid, store = [], [], []
    for body in tqdm(bodies, desc=f"{env.kind}: parse / validate / store_twin"):
        t0 = time.perf_counter()
        twin = json.loads(body)
        t1 = time.perf_counter()
        validate_twin(twin, "bench")
        t2 = time.perf_counter()
        stored = store_twin(env.db, "ingest-direct", twin, "bench-drone", time.time())
        t3 = time.perf_counter()
        assert stored.created
        loads.append(t1 - t0)
        valid.append(t2 - t1)
        store.append(t3 - t2)
    out = {"e2e": e2e, "loads": loads, "validate": valid, "store": store, "statuses": dict(statuses),
           "server": inside, "rest": rest, "gc_full": gc_full, "gc_all": gc_all,
           "products": n_products, "relations": n_relations,
           "body_mb": statistics.mean(len(b) for b in bodies) / 1e6}
    if conf.profile:
        out["profile"] = profile_store(env, bodies[-1])
    return out


@contextlib.contextmanager
def gc_pauses() -> Iterator[list[tuple[int, float]]]:
    """(generation, seconds) of every cyclic-GC collection in the process while inside."""
    pauses: list[tuple[int, float]] = []
    started: list[float] = []

    def callback(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            started.append(time.perf_counter())
        elif started:
            pauses.append((info["generation"], time.perf_counter() - started.pop()))

    gc.callbacks.append(callback)
    try:
        yield pauses
    finally:
        gc.callbacks.remove(callback)


@contextlib.contextmanager
def server_timers() -> Iterator[dict[str, list[float]]]:
    """Time json.loads, validate_twin and store_twin inside the upload handler
    (warehouse/api/twins.py looks them up as module globals at call time; restored after)."""
    import types

    import warehouse.api.twins as handler

    times: dict[str, list[float]] = {"loads": [], "validate": [], "store": []}

    def timed(fn: Any, key: str) -> Any:
        def wrapper(*a: Any, **kw: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                times[key].append(time.perf_counter() - t0)
        return wrapper

    saved = (handler.json, handler.validate_twin, handler.store_twin)
    handler.json = types.SimpleNamespace(loads=timed(json.loads, "loads"), JSONDecodeError=json.JSONDecodeError)
    handler.validate_twin = timed(handler.validate_twin, "validate")
    handler.store_twin = timed(handler.store_twin, "store")
    try:
        yield times
    finally:
        handler.json, handler.validate_twin, handler.store_twin = saved


def profile_store(env: Env, body: bytes, top: int = 14) -> str:
    """cProfile of parse + validate + store_twin for `body` on a fresh yard (not timed)."""
    env.add_yard("ingest-profile")
    prof = cProfile.Profile()
    prof.enable()
    t = json.loads(body)
    validate_twin(t, "bench")
    store_twin(env.db, "ingest-profile", t, "bench-drone", time.time())
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    lines = [ln for ln in buf.getvalue().splitlines() if ln.strip()]
    start = next(i for i, ln in enumerate(lines) if ln.lstrip().startswith("ncalls"))
    head = next((ln.strip() for ln in lines if "function calls" in ln), "")
    return "\n".join([head] + [ln.replace(str(ROOT) + "/", "") for ln in lines[start:]])


# ---------------------------------------------------------------- 2. reads at scale

def build_history(env: Env, conf: Conf, yard_id: str, mode: str, seed: int = 2) -> dict[str, Any]:
    """A yard of `read_products` products and `read_flights` flights (see the module docstring)."""
    rng = random.Random(seed)
    spacing = 0.9 if conf.read_products > 4000 else 1.2
    base = grid_positions(conf.read_products, spacing_m=spacing)
    env.add_yard(yard_id)
    n = conf.read_flights
    real = set(range(n)) if mode == "real" else {0, *range(n - (conf.read_real_flights - 1), n)}
    store_s: list[float] = []
    cloned_s = 0.0
    t_build = time.perf_counter()
    first_id: int | None = None
    for k in tqdm(range(n), desc=f"{env.kind}: history {conf.read_products} products × {n} flights"):
        t_s = T0_S + k * DAY_S
        if k in real:
            twin = jitter(make_twin(Flight(moved_positions(base, rng, moved=20), t_s=t_s, relations_k=1)), rng)
            t0 = time.perf_counter()
            fid = store_twin(env.db, yard_id, twin, "bench-drone", time.time()).flight_id
            store_s.append(time.perf_counter() - t0)
            first_id = first_id if first_id is not None else fid
        else:
            assert first_id is not None
            t0 = time.perf_counter()
            clone_flight(env.db, yard_id, first_id, k, (t_s - T0_S))
            cloned_s += time.perf_counter() - t0
    if mode != "real":
        with env.db.write() as conn:
            conn.execute(products.update().where(products.c.yard_id == yard_id)
                         .values(flights_seen=products.c.flights_seen + (n - len(real))))
    settle_s = None
    if env.kind == "postgresql":
        # What autovacuum does a minute after a bulk load, done now so that it does not share
        # the two cores with the measured reads. (SQLite is left as the app leaves it: the
        # warehouse never runs ANALYZE.)
        t0 = time.perf_counter()
        with env.db.engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
            conn.exec_driver_sql("VACUUM (ANALYZE)")
        settle_s = time.perf_counter() - t0
    with env.db.read() as conn:
        n_sight = conn.execute(sa.select(sa.func.count()).select_from(sightings)
                               .where(sightings.c.yard_id == yard_id)).scalar_one()
        n_prod = conn.execute(sa.select(sa.func.count()).select_from(products)
                              .where(products.c.yard_id == yard_id)).scalar_one()
        n_rel = conn.execute(sa.select(sa.func.count()).select_from(relations)
                             .where(relations.c.yard_id == yard_id)).scalar_one()
    return {"products": n_prod, "flights": n, "sightings": n_sight, "yard_relations": n_rel, "real_flights": len(real),
            "cloned_flights": n - len(real), "store_s": store_s, "cloned_s": cloned_s,
            "build_s": time.perf_counter() - t_build, "vacuum_s": settle_s, "relations_per_flight": len(twin["relations"]),
            "ids": sorted(base)}


def clone_flight(db: Database, yard_id: str, template_id: int, k: int, shift_s: float) -> int:
    """A copy of flight `template_id`'s flights row and sightings, `shift_s` later (no twin body,
    no flight_relations: the read endpoints measured here do not touch those)."""
    with db.write() as conn:
        f = conn.execute(sa.select(flights).where(flights.c.id == template_id)).one()
        values = {c: getattr(f, c) for c in f._fields if c != "id"}
        values.update(twin_sha256=f"cloned-{yard_id}-{k}", received_at=f.received_at + shift_s,
                      started_at=f.started_at + shift_s, ended_at=f.ended_at + shift_s,
                      moved=0, appeared=0, missing=0, relations_changed=0)
        fid = conn.execute(flights.insert().values(**values).returning(flights.c.id)).scalar_one()
        c = sightings.c
        cols = [col.name for col in sightings.c]
        exprs = {name: c[name] for name in cols}
        exprs.update(flight_id=sa.literal(fid, sa.Integer), seen_at=c.seen_at + shift_s,
                     first_seen_at=c.first_seen_at + shift_s, lat=c.lat + k * 1e-9, lon=c.lon + k * 1e-9,
                     x_m=c.x_m + k * 1e-4, y_m=c.y_m + k * 1e-4)
        conn.execute(sightings.insert().from_select(
            cols, sa.select(*[exprs[n].label(n) for n in cols]).where(c.flight_id == template_id)))
    return int(fid)


def bench_reads(env: Env, conf: Conf, yard_id: str, ids: list[str], flights_expected: int,
                seed: int = 3) -> dict[str, Any]:
    rng = random.Random(seed)
    path = f"{API}/{yard_id}/products"
    for _ in range(10):  # warm-up
        env.get(path, {"limit": 50})
        env.get(f"{path}/{rng.choice(ids)}")
    # The cursor walk: every page, in order.
    walk, cursors, seen, cursor = [], [], 0, None
    bar = tqdm(total=len(ids), desc=f"{env.kind}: cursor walk")
    while True:
        params = {"limit": 50, **({"cursor": cursor} if cursor else {})}
        s, r = env.get(path, params)
        r.raise_for_status()
        walk.append(s)
        page = r.json()
        seen += len(page["items"])
        bar.update(len(page["items"]))
        cursor = page["next_cursor"]
        if cursor is None:
            break
        cursors.append(cursor)
    bar.close()
    if seen != len(ids):
        raise RuntimeError(f"cursor walk saw {seen} products, expected {len(ids)}")
    # Random pages, some filtered.
    kinds = (["page"] * 6 + ["status=ok", "status=moved,verify", "min_trust", "q"])
    pages: dict[str, list[float]] = {k: [] for k in set(kinds)}
    bad = Counter()
    for _ in tqdm(range(conf.read_requests), desc=f"{env.kind}: random pages"):
        kind = rng.choice(kinds)
        params: dict[str, Any] = {"limit": 50}
        if kind != "q" and rng.random() < 0.8:
            params["cursor"] = rng.choice(cursors)
        if kind == "status=ok":
            params["status"] = "ok"
        elif kind == "status=moved,verify":
            params["status"] = "moved,verify"
        elif kind == "min_trust":
            params["min_trust"] = 4.0
        elif kind == "q":
            params["q"] = rng.choice(ids)[:-2]  # "P012" + "34"[:0]: ~100 matching ids
        s, r = env.get(path, params)
        if r.status_code != 200:
            bad[r.status_code] += 1
        pages[kind].append(s)
    # One product's history.
    detail, hist_bad = [], 0
    for _ in tqdm(range(conf.read_requests), desc=f"{env.kind}: product history"):
        s, r = env.get(f"{path}/{rng.choice(ids)}")
        if r.status_code != 200:
            bad[r.status_code] += 1
        elif len(r.json()["history"]) != flights_expected:
            hist_bad += 1
        detail.append(s)
    all_pages = [v for vs in pages.values() for v in vs]
    return {"walk": stats_ms(walk), "walk_pages": len(walk), "pages": stats_ms(all_pages),
            "by_kind": {k: stats_ms(v) for k, v in sorted(pages.items())},
            "detail": stats_ms(detail), "bad_statuses": dict(bad), "history_wrong": hist_bad}


def densify_relations(db: Database, yard_id: str, ids: list[str], per_product: int) -> int:
    """Add current relations to the yard until each product has ~`per_product` (to its next
    per_product/2 neighbours in id order, both ways); returns the yard's relation count."""
    from sqlalchemy.dialects import postgresql, sqlite

    half = max(1, per_product // 2)
    rows = [{"yard_id": yard_id, "from_id": a, "to_id": b, "frame": "north-up", "direction": "UP", "trust": 4.0,
             "observations": 3, "flight_id": 1}
            for i, x in enumerate(ids) for y in ids[i + 1:i + 1 + half] for a, b in ((x, y), (y, x))]
    with db.write() as conn:
        insert = sqlite.insert if conn.dialect.name == "sqlite" else postgresql.insert
        stmt = insert(relations).on_conflict_do_nothing()
        for k in range(0, len(rows), 20_000):
            conn.execute(stmt, rows[k:k + 20_000])
    if db.dialect == "postgresql":
        with db.engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
            conn.exec_driver_sql("VACUUM (ANALYZE) relations")
    with db.read() as conn:
        return int(conn.execute(sa.select(sa.func.count()).select_from(relations)
                                .where(relations.c.yard_id == yard_id)).scalar_one())


def bench_dense_relations(env: Env, conf: Conf, yard_id: str, ids: list[str], seed: int = 6) -> dict[str, Any]:
    """Product history again after giving the yard the real daemon's relation density."""
    rng = random.Random(seed)
    t0 = time.perf_counter()
    n_rel = densify_relations(env.db, yard_id, ids, conf.dense_relations_per_product)
    build_s = time.perf_counter() - t0
    path = f"{API}/{yard_id}/products"
    for _ in range(5):
        env.get(f"{path}/{rng.choice(ids)}")
    times, bad = [], 0
    for _ in tqdm(range(conf.dense_requests), desc=f"{env.kind}: product history, dense relations"):
        s, r = env.get(f"{path}/{rng.choice(ids)}")
        bad += r.status_code != 200
        times.append(s)
    return {"yard_relations": n_rel, "build_s": build_s, "detail": stats_ms(times), "bad": bad}


def profile_reads(env: Env, yard_id: str, ids: list[str], n: int = 50, top: int = 10) -> str:
    """cProfile of `n` product-history and `n` page reads in-process (read.py, no HTTP)."""
    from warehouse import read

    rng = random.Random(4)
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(n):
        with env.db.read() as conn:
            read.get_product(conn, yard_id, rng.choice(ids))
        with env.db.read() as conn:
            read.list_products(conn, yard_id, limit=50, cursor=read.encode_cursor([rng.choice(ids)]))
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    lines = [ln for ln in buf.getvalue().splitlines() if ln.strip()]
    start = next(i for i, ln in enumerate(lines) if ln.lstrip().startswith("ncalls"))
    return "\n".join(ln.replace(str(ROOT) + "/", "") for ln in lines[start:])


# ---------------------------------------------------------------- 3. concurrency

def concurrency_twins(conf: Conf, yards: tuple[str, str]) -> list[tuple[str, str, bytes]]:
    """(yard, id prefix, body): twin i goes to yards[i % 2], into its own 24 × 40 m area of the yard."""
    out = []
    for i in range(conf.conc_twins):
        j = i // 2
        x0, y0 = -60.0 + (j % 5) * 24.0 + 1.0, -40.0 + ((j // 5) % 2) * 40.0 + 1.0
        prefix = f"C{i:02d}-"
        pos = grid_positions(conf.conc_products, prefix=prefix, spacing_m=1.0, x0=x0, y0=y0)
        xs = [p[0] for p in pos.values()]
        ys = [p[1] for p in pos.values()]
        area = (min(xs) - 0.8, min(ys) - 0.8, max(xs) + 0.8, max(ys) + 0.8)
        twin = make_twin(Flight(pos, t_s=T0_S + 600.0 * i, seen_area_m=area, relations_k=2))
        out.append((yards[i % 2], prefix, body_of(twin)))
    return out


def bench_concurrency(env: Env, conf: Conf, seed: int = 5) -> dict[str, Any]:
    yards = ("conc-a", "conc-b")
    for y in yards:
        env.add_yard(y)
    work = concurrency_twins(conf, yards)
    bodies = [b for _, _, b in work]
    jobs = [i for i in range(len(work)) for _ in range(2)]
    random.Random(seed).shuffle(jobs)
    headers = {**env.auth("drone"), "Content-Type": "application/json"}

    async def run() -> tuple[float, list[tuple[int, int, Any, float]]]:
        limits = httpx.Limits(max_connections=len(jobs), max_keepalive_connections=len(jobs))
        async with httpx.AsyncClient(base_url=env.base, timeout=180.0, limits=limits, trust_env=False) as client:
            async def one(i: int) -> tuple[int, int, Any, float]:
                t0 = time.perf_counter()
                try:
                    r = await client.post(f"{API}/{work[i][0]}/twins", content=bodies[i], headers=headers)
                except httpx.HTTPError as exc:
                    return i, -1, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0
                body = r.json() if r.headers.get("content-type", "").startswith("application/json") else r.text
                return i, r.status_code, body, time.perf_counter() - t0

            t0 = time.perf_counter()
            res = await asyncio.gather(*(one(i) for i in jobs))
            return time.perf_counter() - t0, list(res)

    wall, results = asyncio.run(run())
    statuses = Counter(code for _, code, _, _ in results)
    non2xx = [(work[i][1], code, str(body)[:200]) for i, code, body, _ in results if not 200 <= code < 300]
    ids_by_twin: dict[int, set[int]] = {}
    for i, code, body, _ in results:
        if 200 <= code < 300:
            ids_by_twin.setdefault(i, set()).add(int(body["flight_id"]))
    # Check through the API.
    api_flights: dict[int, dict[str, Any]] = {}
    for y in yards:
        _, r = env.get(f"{API}/{y}/flights", {"limit": 1000})
        r.raise_for_status()
        for f in r.json()["items"]:
            api_flights[f["id"]] = f
    problems: list[str] = []
    complete = 0
    for i, (yard_id, prefix, _) in enumerate(work):
        ids = ids_by_twin.get(i, set())
        if len(ids) != 1:
            problems.append(f"twin {prefix}: answered flight ids {sorted(ids)}")
            continue
        fid = next(iter(ids))
        f = api_flights.get(fid)
        if f is None or f["yard_id"] != yard_id:
            problems.append(f"twin {prefix}: flight {fid} not listed under {yard_id}")
            continue
        _, r = env.get(f"{API}/{yard_id}/products", {"q": prefix, "limit": 1000})
        items = r.json()["items"] if r.status_code == 200 else []
        good = [p for p in items if p["last_seen"]["flight_id"] == fid and p["flights_seen"] == 1]
        if f["products"] == conf.conc_products and len(good) == conf.conc_products:
            complete += 1
        else:
            problems.append(f"twin {prefix}: flight {fid} says {f['products']} products, API has "
                            f"{len(items)} ({len(good)} last seen by it)")
    with env.db.read() as conn:
        per_flight = dict(conn.execute(sa.select(sightings.c.flight_id, sa.func.count())
                                       .where(sightings.c.yard_id.in_(yards)).group_by(sightings.c.flight_id)).all())
    rows_ok = sum(1 for n in per_flight.values() if n == conf.conc_products)
    # Baseline: the same 40 requests one after the other, to two fresh yards.
    seq_yards = {yards[0]: "seq-a", yards[1]: "seq-b"}
    for y in seq_yards.values():
        env.add_yard(y)
    t0 = time.perf_counter()
    seq_statuses = Counter()
    seq_by_status: dict[int, list[float]] = {}
    for i in tqdm(jobs, desc=f"{env.kind}: the same uploads in sequence"):
        sec, r = env.post_twin(seq_yards[work[i][0]], bodies[i])
        seq_statuses[r.status_code] += 1
        seq_by_status.setdefault(r.status_code, []).append(sec)
    seq_wall = time.perf_counter() - t0
    return {"wall_s": wall, "requests": len(jobs), "statuses": dict(sorted(statuses.items())), "non2xx": non2xx,
            "flights_listed": len(api_flights), "flights_expected": len(work),
            "distinct_answered": len({fid for ids in ids_by_twin.values() for fid in ids}),
            "complete": complete, "problems": problems, "sighting_rows_ok": rows_ok,
            "flights_with_rows": len(per_flight),
            "latency": stats_ms([s for _, _, _, s in results]),
            "created": statuses.get(201, 0), "replayed": statuses.get(200, 0),
            "sequential_wall_s": seq_wall, "sequential_statuses": dict(sorted(seq_statuses.items())),
            "sequential_ms": {code: stats_ms(v) for code, v in sorted(seq_by_status.items())}}


# ---------------------------------------------------------------- 4. a twin from the real daemon

def find_real_twin(explicit: Path | None) -> tuple[Path | None, str]:
    if explicit is not None:
        return (explicit, f"given with --twin ({explicit})") if explicit.is_file() else (None, f"--twin {explicit} does not exist")
    demo = ROOT / "out" / "demo" / "twin.json"
    if demo.is_file():
        return demo, "out/demo/twin.json (make demo)"
    others = sorted((ROOT / "out").glob("**/twin.json")) if (ROOT / "out").is_dir() else []
    for p in others:
        return p, str(p.relative_to(ROOT))
    return None, "no out/demo/twin.json"


def make_daemon_twin(tmp: Path, products: int = 40) -> tuple[Path | None, str]:
    """A twin written by the real daemon (`scanner.daemon.Daemon`, real scanner core) on a
    synthetic sweep with a simulated vehicle over MAVLink (benchmarks/daemon_soak.py's helpers)."""
    try:
        import cv2

        from benchmarks.daemon_soak import (
            SweepSource,
            draw_yard,
            free_udp_port,
            play_vehicle,
        )
        from scanner.daemon import Daemon, make_core, write_twin
        from scanner.daemon_config import CoreConfig, DaemonConfig, MavlinkConfig, OutputConfig
    except Exception as exc:  # noqa: BLE001 - any missing piece means: skip with the reason
        return None, f"cannot run the daemon here ({type(exc).__name__}: {exc})"
    import threading

    cv2.setNumThreads(1)
    out = tmp / "daemon-twin.json"
    canvas = draw_yard(products)

    async def go() -> None:
        mission = {"lane": 0}
        holder: dict[str, Any] = {}
        source = SweepSource(canvas, 10**9, mission, ready=lambda: holder["d"].tracker.state.in_air)
        source.frames = len(source.path)  # one pass over the yard
        port = free_udp_port()
        config = DaemonConfig(OutputConfig(out, snapshot_s=30.0, status_s=5.0),
                              mavlink=MavlinkConfig(url=f"udpin://127.0.0.1:{port}"),
                              core=CoreConfig(tag_size_m=0.20, tau_px=15.0))
        holder["d"] = Daemon(config, source, make_core(config.core, None, source.description), write_twin=write_twin)
        stop = threading.Event()
        sender = threading.Thread(target=play_vehicle, args=(port, mission, stop), daemon=True)
        sender.start()
        try:
            await holder["d"].run(install_signals=False)
        finally:
            stop.set()
            sender.join(timeout=5)

    asyncio.run(go())
    if not out.is_file():
        return None, "the daemon wrote no twin"
    return out, f"made by the real daemon on a synthetic sweep ({products} tags, one pass)"


def bench_real_twin(env: Env, conf: Conf, path: Path, origin: str) -> dict[str, Any]:
    raw = path.read_bytes()
    twin = json.loads(raw)
    validate_twin(twin, str(path))
    body = body_of(twin)
    e2e, store, valid = [], [], []
    for k in range(conf.demo_repeats):
        env.add_yard(f"demo-http-{k}", DEMO_YARD)
        s, r = env.post_twin(f"demo-http-{k}", body)
        if r.status_code != 201:
            raise RuntimeError(f"real twin upload answered {r.status_code}: {r.text[:300]}")
        e2e.append(s)
        env.add_yard(f"demo-direct-{k}", DEMO_YARD)
        t = json.loads(body)
        t0 = time.perf_counter()
        validate_twin(t, "bench")
        t1 = time.perf_counter()
        store_twin(env.db, f"demo-direct-{k}", t, "bench-drone", time.time())
        valid.append(t1 - t0)
        store.append(time.perf_counter() - t1)
    _, r = env.get(f"{API}/demo-http-0")
    placed = sum(1 for p in twin["products"] if (p.get("position") or {}).get("lat") is not None)
    return {"origin": origin, "path": str(path), "products": len(twin["products"]), "placed": placed,
            "relations": len(twin["relations"]), "body_mb": len(body) / 1e6,
            "seen_area": twin.get("seen_area") is not None, "e2e": e2e, "validate": valid, "store": store,
            "yard_products": r.json().get("products") if r.status_code == 200 else None,
            "source_kind": (twin.get("source") or {}).get("kind")}


# ---------------------------------------------------------------- one database

def run_database(kind: str, conf: Conf, history: str, real_twin: tuple[Path | None, str]) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix=f"warehouse-bench-{kind}-") as tmp_s:
        tmp = Path(tmp_s)
        if kind == "postgresql":
            tmp.chmod(0o755)  # the server runs as `nobody` when we are root
        t_start = time.perf_counter()
        with environment(kind, tmp) as env:
            res: dict[str, Any] = {"version": env.version, "kind": kind}
            print(f"[{kind}] {env.version}, server {env.base}", flush=True)
            res["ingest"] = bench_ingest(env, conf, *ingest_bodies(conf))
            i = res["ingest"]
            print(f"[{kind}] ingest {i['products']} products / {i['relations']} relations: end to end median "
                  f"{statistics.median(i['e2e']):.3f} s, max {max(i['e2e']):.3f} s (target {INGEST_TARGET_S} s); "
                  "inside the server json.loads / validate_twin / store_twin "
                  + " / ".join(f"{statistics.median(i['server'][k]):.3f}" for k in ("loads", "validate", "store"))
                  + f" s; alone: store_twin {statistics.median(i['store']):.3f} s, validate_twin "
                  f"{statistics.median(i['validate']):.3f} s",
                  flush=True)
            h = build_history(env, conf, "big", history)
            res["history"] = {k: v for k, v in h.items() if k != "ids"}
            print(f"[{kind}] history: {h['products']} products, {h['flights']} flights, {h['sightings']} sightings "
                  f"in {h['build_s']:.1f} s (store_twin of a {conf.read_products}-product flight: median "
                  f"{statistics.median(h['store_s']):.2f} s)", flush=True)
            res["reads"] = bench_reads(env, conf, "big", h["ids"], conf.read_flights)
            rd = res["reads"]
            print(f"[{kind}] products page p50 {rd['pages']['p50']:.1f} ms p95 {rd['pages']['p95']:.1f} ms; "
                  f"product history p50 {rd['detail']['p50']:.1f} ms p95 {rd['detail']['p95']:.1f} ms", flush=True)
            if conf.profile:
                res["read_profile"] = profile_reads(env, "big", h["ids"])
            res["dense"] = bench_dense_relations(env, conf, "big", h["ids"])
            dn = res["dense"]
            print(f"[{kind}] product history with {dn['yard_relations']} relations in the yard: p50 "
                  f"{dn['detail']['p50']:.1f} ms p95 {dn['detail']['p95']:.1f} ms", flush=True)
            res["concurrency"] = bench_concurrency(env, conf)
            c = res["concurrency"]
            print(f"[{kind}] concurrency: {c['requests']} uploads in {c['wall_s']:.2f} s, statuses {c['statuses']}, "
                  f"{c['flights_listed']} flights (expected {c['flights_expected']}), complete {c['complete']}",
                  flush=True)
            path, why = real_twin
            if path is None:
                res["real_twin"] = {"skipped": why}
                print(f"[{kind}] real twin: skipped ({why})", flush=True)
            else:
                res["real_twin"] = bench_real_twin(env, conf, path, why)
                rt = res["real_twin"]
                print(f"[{kind}] real twin ({rt['products']} products, {rt['relations']} relations): end to end "
                      f"{statistics.median(rt['e2e']):.3f} s, store_twin {statistics.median(rt['store']):.3f} s",
                      flush=True)
        res["wall_s"] = time.perf_counter() - t_start
        return res


# ---------------------------------------------------------------- the report

def fmt_s(v: float) -> str:
    return f"{v:.3f} s"


def fmt_ms(v: float) -> str:
    return f"{v:.1f} ms"


def verdict(ok: bool) -> str:
    return "✓ met" if ok else "✗ NOT met"


def reads_conditions(conf: Conf, hist: dict[str, Any], history: str, walk_pages: Any) -> str:
    if history == "real":
        built = f"All {hist.get('flights')} flights stored with `store_twin`."
    else:
        built = (f"{hist.get('real_flights', '?')} flights (the first and the last "
                 f"{hist.get('real_flights', 1) - 1}) stored with `store_twin` (jitter, 20 products moved per "
                 f"flight); the {hist.get('cloned_flights', '?')} in between cloned from the first with "
                 "`INSERT … SELECT` (sightings and flights rows; no twin bodies or flight_relations, which these "
                 "reads do not touch), then `flights_seen` raised to match.")
    return (f"Reads: a yard of {hist.get('products', '?')} products with {hist.get('flights', '?')} flights "
            f"({hist.get('sightings', '?')} sightings rows; each flight sights every product, `relations_k=1`, "
            f"{hist.get('relations_per_flight', '?')} relations per flight, {hist.get('yard_relations', '?')} "
            f"current relations in the yard). {built} PostgreSQL then gets `VACUUM (ANALYZE)` (what autovacuum "
            "would do shortly after, done before the reads so it does not compete with them); SQLite is left as "
            f"the app leaves it (no ANALYZE). Requests: the full cursor walk ({walk_pages} pages of 50), "
            f"{conf.read_requests} random `GET …/products?limit=50` (60 % plain page at a random cursor, 10 % "
            "each `status=ok`, `status=moved,verify`, `min_trust=4`, `q=<id prefix>`; 80 % of the filtered ones "
            f"at a random cursor), {conf.read_requests} `GET …/products/{{pid}}` of random products "
            f"({hist.get('flights', '?')} history rows each); after 10 warm-up requests of each. Latency measured "
            "at the client. Then the yard's current relations are raised to the real daemon's density "
            f"(~{conf.dense_relations_per_product} per product: a 1,000-product daemon twin has ~17,000, "
            f"benchmarks/daemon_soak.py) by bulk insert, and {conf.dense_requests} product histories are "
            "requested again.")


def target_summary(results: dict[str, dict[str, Any]], kinds: list[str]) -> list[str]:
    name = {"sqlite": "SQLite", "postgresql": "PostgreSQL"}
    out = []
    if "sqlite" in results:
        e2e = results["sqlite"]["ingest"]["e2e"]
        ok = max(e2e) <= INGEST_TARGET_S
        out.append(f"ingest of a 1,000-product twin end to end on SQLite ≤ {INGEST_TARGET_S} s: "
                   f"{'met' if ok else 'NOT met'} (median {statistics.median(e2e):.3f} s, max {max(e2e):.3f} s)")
    for key, what in (("pages", "products page"), ("detail", "product with history")):
        parts = []
        for k in kinds:
            p95 = results[k]["reads"][key]["p95"]
            parts.append(f"{name[k]} {'met' if p95 <= READ_TARGET_MS else 'NOT met'} (p95 {p95:.1f} ms)")
        out.append(f"{what} p95 ≤ {READ_TARGET_MS:.0f} ms: " + ", ".join(parts))
    parts = []
    for k in kinds:
        d = results[k]["dense"]
        parts.append(f"{name[k]} {'met' if d['detail']['p95'] <= READ_TARGET_MS else 'NOT met'} "
                     f"(p95 {d['detail']['p95']:.1f} ms)")
    out.append(f"product with history p95 ≤ {READ_TARGET_MS:.0f} ms with the daemon's relation density "
               f"({results[kinds[0]]['dense']['yard_relations']} relations): " + ", ".join(parts))
    parts = []
    for k in kinds:
        c = results[k]["concurrency"]
        ok = (c["flights_listed"] == c["flights_expected"] == c["distinct_answered"] == c["complete"]
              == c["sighting_rows_ok"] and not c["non2xx"])
        parts.append(f"{name[k]} {'none lost, none duplicated, all complete' if ok else 'PROBLEMS (below)'}")
    out.append("concurrent uploads with retries: " + ", ".join(parts))
    return out


def kind_cell(kind: str) -> Any:
    def cell(r: dict[str, Any]) -> str:
        k = r["reads"]["by_kind"][kind]
        return f"{fmt_ms(k['p50'])} / {fmt_ms(k['p95'])} ({k['n']})"
    return cell


def report(results: dict[str, dict[str, Any]], skipped: dict[str, str], conf: Conf, history: str,
           quick: bool, total_s: float) -> str:
    kinds = [k for k in ("sqlite", "postgresql") if k in results]
    med = statistics.median

    def row(name: str, target: str, cell: Any) -> str:
        cells = []
        for k in kinds:
            try:
                cells.append(cell(results[k]))
            except (KeyError, ValueError, statistics.StatisticsError):
                cells.append("—")
        return f"| {name} | {target} | " + " | ".join(cells) + " |"

    any_r = results[kinds[0]] if kinds else {}
    ing = any_r.get("ingest", {})
    hist = any_r.get("history", {})
    conditions = [
        ", ".join(results[k]["version"] for k in kinds) + f", SQLAlchemy {sa.__version__}, httpx {httpx.__version__}"
        + (" (`--quick`: a smaller yard, fewer requests)." if quick else "."),
        ("The real app (`create_app`) under uvicorn on 127.0.0.1 in a thread of the benchmark's process; "
         "httpx over loopback HTTP with keep-alive and a bearer token. Client and server share the GIL; "
         "request bodies are encoded before the clock starts. Responses over 2 KiB are gzipped (httpx asks "
         "for it)."),
        ("SQLite: a file in a temp dir, WAL, `synchronous=FULL` (the warehouse's settings). PostgreSQL: a "
         "throw-away cluster (tests/warehouse/pg.py: fsync off, synchronous_commit off, shared_buffers 32 MB), "
         "psycopg 3."),
        (f"Ingest: {conf.ingest_twins} distinct twins (tests/warehouse/twins.py) of {ing.get('products', '?')} "
         f"products and {ing.get('relations', '?')} relations (`relations_k={conf.ingest_relations_k}`), "
         f"{ing.get('body_mb', math.nan):.2f} MB of JSON each, one hour apart, positions jittered ~1 cm (after "
         "pairing, so relation pairs stay) and 5 products moved 2 m each time; posted in turn to one yard (the "
         "first creates 1,000 products, the others merge into them). Storage alone, `validate_twin` alone and "
         "`json.loads` alone: the same twins, in-process, on a second yard."),
        reads_conditions(conf, hist, history, any_r.get("reads", {}).get("walk_pages", "?")),
        (f"Concurrency: {conf.conc_twins} distinct twins of {conf.conc_products} products (own ids, own area "
         f"and seen area, half to a second yard), each sent twice: {2 * conf.conc_twins} POSTs in flight at once "
         "from one httpx.AsyncClient (shuffled order). Checked through the API afterwards."),
    ]
    lines = [
        header("Warehouse benchmark", conditions, load_start=LOAD["start"], elapsed_s=total_s).rstrip("\n"),
        "",
        "## Results",
        "",
        "| metric | target | " + " | ".join({"sqlite": "SQLite", "postgresql": "PostgreSQL"}[k] for k in kinds) + " |",
        "|---|---|" + "---|" * len(kinds),
        row(f"ingest end to end (HTTP POST), median / max over {conf.ingest_twins}", f"≤ {INGEST_TARGET_S} s (SQLite)",
            lambda r: f"{fmt_s(med(r['ingest']['e2e']))} / {fmt_s(max(r['ingest']['e2e']))} "
                      + (verdict(max(r['ingest']['e2e']) <= INGEST_TARGET_S) if r["kind"] == "sqlite"
                         else "(no target)")),
        row("ingest end to end, first twin (all appear) / later (merge) median", "",
            lambda r: f"{fmt_s(r['ingest']['e2e'][0])} / {fmt_s(med(r['ingest']['e2e'][1:]))}"),
        row("… inside the server: json.loads / validate_twin / store_twin, median", "",
            lambda r: " / ".join(fmt_s(med(r["ingest"]["server"][k])) for k in ("loads", "validate", "store"))),
        row("… the rest (upload, HTTP, framework, threadpool hops), median", "",
            lambda r: fmt_s(med(r["ingest"]["rest"]))),
        row("… of which cyclic GC pauses (all generations / full collections), mean per upload", "",
            lambda r: f"{1000 * statistics.mean(r['ingest']['gc_all']):.0f} ms / "
                      f"{1000 * statistics.mean(r['ingest']['gc_full']):.0f} ms "
                      f"({sum(1 for v in r['ingest']['gc_full'] if v)} of {len(r['ingest']['gc_full'])} uploads had a full one)"),
        row("store_twin alone (in-process), median / max", "",
            lambda r: f"{fmt_s(med(r['ingest']['store']))} / {fmt_s(max(r['ingest']['store']))}"),
        row("validate_twin alone, median", "", lambda r: fmt_s(med(r["ingest"]["validate"]))),
        row("json.loads alone, median", "", lambda r: fmt_s(med(r["ingest"]["loads"]))),
        row(f"store_twin of a {conf.read_products}-product flight (history build), median", "",
            lambda r: fmt_s(med(r["history"]["store_s"]))),
        row("history build, total", "", lambda r: f"{r['history']['build_s']:.1f} s"
            + (f" (of which VACUUM ANALYZE {r['history']['vacuum_s']:.1f} s)" if r["history"]["vacuum_s"] else "")),
        row("products page (limit 50), p50 / p95 / max", f"p95 ≤ {READ_TARGET_MS:.0f} ms",
            lambda r: f"{fmt_ms(r['reads']['pages']['p50'])} / {fmt_ms(r['reads']['pages']['p95'])} / "
                      f"{fmt_ms(r['reads']['pages']['max'])} {verdict(r['reads']['pages']['p95'] <= READ_TARGET_MS)}"),
        *[row(f"… {kind}, p50 / p95 (n)", "", kind_cell(kind))
          for kind in ("page", "status=ok", "status=moved,verify", "min_trust", "q")],
        row("cursor walk over every page, p50 / p95", "", lambda r: f"{fmt_ms(r['reads']['walk']['p50'])} / "
                                                                   f"{fmt_ms(r['reads']['walk']['p95'])}"),
        row("product with history, p50 / p95 / max", f"p95 ≤ {READ_TARGET_MS:.0f} ms",
            lambda r: f"{fmt_ms(r['reads']['detail']['p50'])} / {fmt_ms(r['reads']['detail']['p95'])} / "
                      f"{fmt_ms(r['reads']['detail']['max'])} {verdict(r['reads']['detail']['p95'] <= READ_TARGET_MS)}"),
        row(f"product with history, yard relations raised to ~{conf.dense_relations_per_product}/product "
            f"(the daemon's density), p50 / p95 ({conf.dense_requests} requests)", f"p95 ≤ {READ_TARGET_MS:.0f} ms",
            lambda r: f"{fmt_ms(r['dense']['detail']['p50'])} / {fmt_ms(r['dense']['detail']['p95'])} "
                      f"({r['dense']['yard_relations']} relations) {verdict(r['dense']['detail']['p95'] <= READ_TARGET_MS)}"),
        row("read errors (non-200, wrong history length)", "0",
            lambda r: f"{sum(r['reads']['bad_statuses'].values())}, {r['reads']['history_wrong']}"),
        row(f"concurrent uploads: wall time for {2 * conf.conc_twins}", "",
            lambda r: f"{r['concurrency']['wall_s']:.2f} s (per request p50 {r['concurrency']['latency']['p50']:.0f} ms, "
                      f"max {r['concurrency']['latency']['max']:.0f} ms)"),
        row(f"… the same {2 * conf.conc_twins} uploads one after the other (baseline)", "",
            lambda r: f"{r['concurrency']['sequential_wall_s']:.2f} s (new twin p50 "
                      f"{r['concurrency']['sequential_ms'][201]['p50']:.0f} ms, re-sent twin p50 "
                      f"{r['concurrency']['sequential_ms'][200]['p50']:.0f} ms)"),
        row("… statuses", f"{conf.conc_twins}× 201 + {conf.conc_twins}× 200",
            lambda r: ", ".join(f"{n}× {c}" for c, n in r["concurrency"]["statuses"].items())),
        row("… flights listed by the API / distinct ids answered", f"{conf.conc_twins} / {conf.conc_twins}",
            lambda r: f"{r['concurrency']['flights_listed']} / {r['concurrency']['distinct_answered']} "
                      f"{verdict(r['concurrency']['flights_listed'] == conf.conc_twins == r['concurrency']['distinct_answered'])}"),
        row("… flights with all their sightings (API / rows)", f"{conf.conc_twins} / {conf.conc_twins}",
            lambda r: f"{r['concurrency']['complete']} / {r['concurrency']['sighting_rows_ok']} "
                      f"{verdict(r['concurrency']['complete'] == conf.conc_twins == r['concurrency']['sighting_rows_ok'])}"),
    ]
    rt_any = next((results[k]["real_twin"] for k in kinds if "skipped" not in results[k]["real_twin"]), None)
    if rt_any is not None:
        lines.append(row("real daemon twin: end to end / store_twin / validate, median", "",
                         lambda r: f"{fmt_s(med(r['real_twin']['e2e']))} / {fmt_s(med(r['real_twin']['store']))} / "
                                   f"{fmt_s(med(r['real_twin']['validate']))}"))
    lines.append(row("time for this database", "", lambda r: f"{r['wall_s']:.0f} s"))
    lines += ["", "Targets:", ""] + [f"- {t}" for t in target_summary(results, kinds)]
    for k, why in skipped.items():
        lines += ["", f"{ {'sqlite': 'SQLite', 'postgresql': 'PostgreSQL'}[k]}: skipped — {why}"]
    lines += ["", "## The twin from the real scanner daemon", ""]
    if rt_any is None:
        lines.append("Skipped: " + "; ".join(results[k]["real_twin"]["skipped"] for k in kinds))
    else:
        lines.append(
            f"{rt_any['origin']}: {rt_any['products']} products ({rt_any['placed']} with lat/lon), "
            f"{rt_any['relations']} relations, {rt_any['body_mb'] * 1000:.0f} kB, source kind "
            f"`{rt_any['source_kind']}`, {'with' if rt_any['seen_area'] else 'without'} seen_area; posted to "
            f"missions/demo-yard.geojson registered as a yard ({conf.demo_repeats} fresh yard(s), each a first "
            f"flight). The yard then lists {rt_any['yard_products']} products.")
    problems = [(k, p) for k in kinds for p in results[k]["concurrency"]["problems"] + [
        f"non-2xx {c}: {t} {b}" for t, c, b in results[k]["concurrency"]["non2xx"]]]
    if problems:
        lines += ["", "## Problems seen", ""] + [f"- {k}: {p}" for k, p in problems[:40]]
    profs = [(k, results[k]["ingest"].get("profile")) for k in kinds if results[k]["ingest"].get("profile")]
    if profs:
        lines += ["", ("## Where ingest time goes (cProfile, one 1,000-product twin, parse + validate + "
                       "store_twin, by own time)"), ""]
        for k, p in profs:
            lines += [f"{k}:", "", "```", p, "```", ""]
    rprofs = [(k, results[k].get("read_profile")) for k in kinds if results[k].get("read_profile")]
    if rprofs:
        lines += ["## Where read time goes (cProfile, 50 product histories + 50 pages in-process, no HTTP)", ""]
        for k, p in rprofs:
            lines += [f"{k}:", "", "```", p, "```", ""]
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", choices=("sqlite", "postgresql", "both"), default="both")
    ap.add_argument("--quick", action="store_true", help="a ~1 minute sanity run (smaller yard, fewer requests)")
    ap.add_argument("--history", choices=("cloned", "real"), default="cloned",
                    help="build the read yard's middle flights by SQL cloning (default) or all with store_twin")
    ap.add_argument("--twin", type=Path, help="a twin from the real daemon (default: out/demo/twin.json)")
    ap.add_argument("--no-daemon-twin", action="store_true",
                    help="without a real twin, skip it instead of making one with the daemon")
    ap.add_argument("--no-profile", action="store_true", help="skip the cProfile runs")
    ap.add_argument("--results", type=Path, default=RESULTS, help=f"Markdown output (default {RESULTS.relative_to(ROOT)})")
    args = ap.parse_args(argv)
    conf = QUICK if args.quick else Conf()
    if args.no_profile:
        conf = replace(conf, profile=False)
    kinds = ["sqlite", "postgresql"] if args.db == "both" else [args.db]
    t_all = time.perf_counter()
    LOAD["start"] = load_average()
    results: dict[str, dict[str, Any]] = {}
    skipped: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="warehouse-bench-twin-") as twin_tmp:
        real = find_real_twin(args.twin)
        if real[0] is None and not args.no_daemon_twin:
            print(f"real twin: {real[1]}; making one with the real daemon on a synthetic sweep …", flush=True)
            t0 = time.perf_counter()
            real = make_daemon_twin(Path(twin_tmp))
            print(f"real twin: {real[1]} ({time.perf_counter() - t0:.0f} s)", flush=True)
        elif real[0] is None:
            real = (None, real[1] + " (and --no-daemon-twin)")
        for kind in kinds:
            if kind == "postgresql":
                why = reason_postgres_missing()
                if why is not None:
                    skipped[kind] = why
                    print(f"[postgresql] skipped: {why}", flush=True)
                    continue
            results[kind] = run_database(kind, conf, args.history, real)
    total = time.perf_counter() - t_all
    if not results:
        print("nothing ran")
        return 1
    md = report(results, skipped, conf, args.history, args.quick, total)
    print()
    print(md)
    write_results(args.results, md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
