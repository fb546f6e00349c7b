"""Pages benchmark: the yard page of a 1,000-product yard with ~4,000 relations in headless Chromium.

It builds a yard (tests/warehouse/twins.py: ``make_twin(Flight(grid_positions(1000), relations_k=2))``),
serves it with uvicorn on 127.0.0.1, signs in, and loads /yards/{id} `--runs` times, each in a
fresh browser context (cold cache). It measures:

* map drawn — from navigation start to the page's ``performance.mark("map-drawn")``, which
  static/app.js sets once the map is drawn and its pan/zoom, filters and live update are wired
  (median and p95 over the runs), and the server's time to the first byte of the HTML;
* bytes — the page with all its assets (HTML, CSS, JS, icon), as transferred (gzip) and decoded.

Targets: map drawn ≤ 1.5 s, page + assets ≤ 1 MB. Prints the numbers and writes
benchmarks/results/pages_bench.md. Run: ``.venv/bin/python benchmarks/pages_bench.py``.

``--screenshots DIR`` instead takes the README's screenshots (DIR/warehouse-yard.png,
DIR/warehouse-product.png) at 1280×800: of a realistic yard served locally (200 stacks in
blocks, a second flight where some moved, went missing or are new), or, with ``--url`` and
``--token`` (an operator's token), of any running warehouse (``--yard``, ``--product`` pick
what to show; else the first yard and the most interesting product of its queue).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any
from urllib.parse import quote

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.results_io import header, load_average, results_path, write_results
from tests.warehouse.browser import launch, reason_chromium_missing
from tests.warehouse.pages_fixtures import (
    make_app,
    running_server,
    seed_warehouse,
    yard_flights,
)
from tests.warehouse.twins import Flight, grid_positions

TARGET_MS = 1500.0
TARGET_BYTES = 1_000_000
RESULTS = results_path("pages_bench")
VIEWPORT = {"width": 1280, "height": 800}


def sign_in(page: Any, base_url: str, token: str) -> None:
    """Sign in through the login form with an operator token."""
    page.goto(f"{base_url}/login")
    page.fill("#token", token)
    page.click("button[value=token]")
    page.wait_for_load_state("load")
    if "/login" in page.url:
        raise RuntimeError("sign-in failed: is the token an operator's token?")


def p95(values: list[float]) -> float:
    """The nearest-rank 95th percentile."""
    ordered = sorted(values)
    return ordered[max(0, math.ceil(0.95 * len(ordered)) - 1)]


def measure(base_url: str, token: str, yard_id: str, runs: int) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    url = f"{base_url}/yards/{quote(yard_id, safe='')}"
    drawn, ttfb, sizes = [], [], []
    with sync_playwright() as pw:
        browser = launch(pw)
        try:
            ctx = browser.new_context(viewport=VIEWPORT)
            sign_in(ctx.new_page(), base_url, token)
            state = ctx.storage_state()
            ctx.close()
            for run in range(runs + 1):  # run 0 warms the server up and is not counted
                ctx = browser.new_context(viewport=VIEWPORT, storage_state=state)
                page = ctx.new_page()
                responses: list[Any] = []
                page.on("response", responses.append)
                page.goto(url, wait_until="load")
                page.wait_for_selector("body[data-map-ready='1']", state="attached", timeout=30_000)
                t = page.evaluate("performance.getEntriesByName('map-drawn')[0].startTime")
                nav = page.evaluate("(() => { const n = performance.getEntriesByType('navigation')[0];"
                                    " return n.responseStart - n.requestStart; })()")
                n_markers = page.locator("#mk [data-product-id]").count()
                n_rows = page.locator("#rows tr").count()
                transferred = decoded = 0
                files = []
                for r in responses:
                    if r.request.resource_type not in ("document", "stylesheet", "script", "image", "font"):
                        continue
                    body = r.body()
                    sz = r.request.sizes()
                    transferred += sz["responseBodySize"] + sz["responseHeadersSize"]
                    decoded += len(body)
                    files.append((r.url.replace(base_url, ""), sz["responseBodySize"], len(body)))
                ctx.close()
                if run == 0:
                    continue
                drawn.append(float(t))
                ttfb.append(float(nav))
                sizes.append((transferred, decoded, files, n_markers, n_rows))
        finally:
            browser.close()
    return {"drawn": drawn, "ttfb": ttfb, "sizes": sizes}


def benchmark(args: argparse.Namespace) -> int:
    missing = reason_chromium_missing()
    if missing:
        print(f"cannot run: {missing}", file=sys.stderr)
        return 2
    load_start = load_average()
    t_run = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="pages-bench-") as tmp:
        work = Path(tmp)
        t0 = time.perf_counter()
        flight = Flight(grid_positions(args.products), relations_k=2)
        seeded = seed_warehouse(f"sqlite:///{work}/warehouse.db", work, flights=[flight])
        with seeded.db.read() as conn:
            from warehouse import read

            n_rel = len(read.yard_relations(conn, seeded.yard_id))
            n_prod = len(read.all_products(conn, seeded.yard_id))
        print(f"yard: {n_prod} products, {n_rel} relations (built in {time.perf_counter() - t0:.1f} s)")
        try:
            with running_server(make_app(seeded)) as base_url:
                res = measure(base_url, seeded.token, seeded.yard_id, args.runs)
        finally:
            seeded.db.close()
    drawn, ttfb = res["drawn"], res["ttfb"]
    transferred, decoded, files, n_markers, n_rows = res["sizes"][-1]
    med, worst = statistics.median(drawn), p95(drawn)
    ok_time, ok_bytes = worst <= TARGET_MS, transferred <= TARGET_BYTES and decoded <= TARGET_BYTES
    lines = [
        f"map drawn      median {med:.0f} ms, p95 {worst:.0f} ms over {len(drawn)} runs "
        f"(target ≤ {TARGET_MS:.0f} ms: {'met' if ok_time else 'MISSED'})",
        f"server (TTFB)  median {statistics.median(ttfb):.0f} ms",
        f"bytes          {transferred / 1000:.0f} kB transferred (gzip), {decoded / 1000:.0f} kB decoded "
        f"(target ≤ {TARGET_BYTES / 1e6:.0f} MB: {'met' if ok_bytes else 'MISSED'})",
        f"page           {n_markers} markers, {n_rows} table rows",
    ]
    print("\n".join(lines))
    for name, enc, dec in files:
        print(f"  {name:<40} {enc / 1000:8.1f} kB gzip {dec / 1000:8.1f} kB")
    load = os.getloadavg()[0]
    print(f"load average   {load:.2f} (1 min) on {os.cpu_count()} CPUs")
    write_report(n_prod, n_rel, drawn, ttfb, transferred, decoded, files, ok_time and ok_bytes, args.runs,
                 load_start, time.perf_counter() - t_run)
    return 0 if ok_time and ok_bytes else 1


def write_report(n_prod: int, n_rel: int, drawn: list[float], ttfb: list[float], transferred: int, decoded: int,
                 files: list[tuple[str, int, int]], ok: bool, runs: int, load_start: tuple[float, float, float],
                 elapsed_s: float) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = launch(pw)
        version = browser.version
        browser.close()
    rows = "\n".join(f"| `{name.split('?')[0]}` | {enc / 1000:.1f} | {dec / 1000:.1f} |" for name, enc, dec in files)
    top = header("Pages benchmark (`benchmarks/pages_bench.py`)", [
        f"Chromium {version} (headless, system binary); uvicorn on 127.0.0.1; SQLite (WAL); viewport 1280×800.",
        "Each run in a fresh browser context (cold cache), after one warm-up run. The server and Chromium share "
        f"the machine's {os.cpu_count()} CPUs with whatever else runs.",
    ], load_start=load_start, elapsed_s=elapsed_s)
    write_results(RESULTS, top + f"""The yard page `/yards/{{id}}` of a yard with **{n_prod} products and {n_rel} relations**
(`make_twin(Flight(grid_positions({n_prod}), relations_k=2))`): the outline, one marker per product, the trust
graph, and the product table with all {n_prod} rows, server-rendered.

| measure | result | target |
|---|---|---|
| navigation start → map drawn (`performance.mark("map-drawn")`), median | {statistics.median(drawn):.0f} ms | |
| navigation start → map drawn, p95 ({runs} runs) | {p95(drawn):.0f} ms | ≤ 1500 ms |
| server time to first byte of the HTML, median | {statistics.median(ttfb):.0f} ms | |
| page + assets as transferred (gzip, with headers) | {transferred / 1000:.0f} kB | ≤ 1 MB |
| page + assets decoded | {decoded / 1000:.0f} kB | ≤ 1 MB |

All runs (ms): {", ".join(f"{v:.0f}" for v in drawn)}. Targets {'met' if ok else 'NOT met'}.

| file | gzip kB | decoded kB |
|---|---|---|
{rows}
""")


# ---------------------------------------------------------------- screenshots

def take_screenshots(base_url: str, token: str, out_dir: Path, *, yard_id: str | None = None,
                     product_id: str | None = None) -> list[Path]:
    """The yard page and a product page of `base_url` at 1280×800, as PNGs in `out_dir`."""
    import httpx
    from playwright.sync_api import sync_playwright

    api = httpx.Client(base_url=base_url, headers={"Authorization": f"Bearer {token}"}, timeout=30)
    if yard_id is None:
        yards = api.get("/api/v1/yards").raise_for_status().json()["items"]
        if not yards:
            raise RuntimeError("the warehouse has no yard")
        yard_id = max(yards, key=lambda y: y["products"])["id"]
    if product_id is None:
        queue = api.get(f"/api/v1/yards/{quote(yard_id, safe='')}/verifications",
                        params={"limit": 1000}).raise_for_status().json()["items"]
        moved = [p for p in queue if any(r["reason"] in ("moved", "two_places") for r in p["reasons"])]
        pick = (moved or queue or api.get(f"/api/v1/yards/{quote(yard_id, safe='')}/products",
                                          params={"limit": 1}).raise_for_status().json()["items"])
        if not pick:
            raise RuntimeError("the yard has no product")
        product_id = pick[0]["id"]
    out_dir.mkdir(parents=True, exist_ok=True)
    shots = [out_dir / "warehouse-yard.png", out_dir / "warehouse-product.png"]
    with sync_playwright() as pw:
        browser = launch(pw)
        try:
            ctx = browser.new_context(viewport=VIEWPORT, device_scale_factor=1)
            page = ctx.new_page()
            sign_in(page, base_url, token)
            page.goto(f"{base_url}/yards/{quote(yard_id, safe='')}")
            page.wait_for_selector("body[data-map-ready='1']", state="attached")
            page.mouse.move(0, 0)
            page.screenshot(path=str(shots[0]))
            page.goto(f"{base_url}/yards/{quote(yard_id, safe='')}/products/{quote(product_id, safe='')}")
            page.wait_for_selector("body[data-map-ready='1']", state="attached")
            page.screenshot(path=str(shots[1]))
            ctx.close()
        finally:
            browser.close()
    return shots


def demo_screenshots(out_dir: Path) -> list[Path]:
    """Screenshots of a realistic yard: 200 stacks, two flights, a few verifications."""
    from warehouse import read
    from warehouse.verify import apply_verification

    with tempfile.TemporaryDirectory(prefix="pages-shots-") as tmp:
        work = Path(tmp)
        seeded = seed_warehouse(f"sqlite:///{work}/warehouse.db", work, yard_name="North yard",
                                flights=list(yard_flights(200)))
        try:
            with seeded.db.read() as conn:
                queue = read.verification_queue(conn, seeded.yard_id, limit=1000).items
            for item, action in zip([q for q in queue if q["reasons"][0]["reason"] == "low_trust"][:3],
                                    ("confirm", "confirm", "reject")):
                with seeded.db.read() as conn:
                    tag = read.get_product(conn, seeded.yard_id, item["id"])["etag"]
                apply_verification(seeded.db, seeded.yard_id, item["id"], action=action, note="checked on site",
                                   by="alice", if_match=tag, now_s=time.time())
            with running_server(make_app(seeded)) as base_url:
                return take_screenshots(base_url, seeded.token, out_dir, yard_id=seeded.yard_id)
        finally:
            seeded.db.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--products", type=int, default=1000)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--screenshots", type=Path, metavar="DIR", help="take the README screenshots into DIR instead")
    ap.add_argument("--url", help="with --screenshots: a running warehouse (else a realistic yard is served)")
    ap.add_argument("--token", help="with --url: an operator's token")
    ap.add_argument("--yard", help="with --url: the yard to show (default: the one with most products)")
    ap.add_argument("--product", help="with --url: the product to show (default: the first moved one in the queue)")
    args = ap.parse_args(argv)
    if args.screenshots is not None:
        missing = reason_chromium_missing()
        if missing:
            print(f"cannot take screenshots: {missing}", file=sys.stderr)
            return 2
        if args.url:
            if not args.token:
                ap.error("--url needs --token (an operator's token)")
            shots = take_screenshots(args.url.rstrip("/"), args.token, args.screenshots, yard_id=args.yard,
                                     product_id=args.product)
        else:
            shots = demo_screenshots(args.screenshots)
        for s in shots:
            print(f"wrote {s}")
        return 0
    return benchmark(args)


if __name__ == "__main__":
    sys.exit(main())
