"""The operator's pages in a real browser: the system Chromium through Playwright, against a real
uvicorn server on 127.0.0.1 in a background thread.

Without Chromium (or Playwright) these tests skip with the reason; with CI=true they fail instead.
Every page is watched for console errors, page errors, dialogs (alert/confirm/prompt) and
Content-Security-Policy violations.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pytest

from tests.warehouse.browser import launch, reason_chromium_missing
from tests.warehouse.pages_fixtures import (
    DAY_S,
    T0_S,
    Seeded,
    add_yard_with,
    clone_seeded,
    make_app,
    running_server,
    seed_warehouse,
    two_flights,
)
from tests.warehouse.twins import Flight, grid_positions, make_twin

HOSTILE_NAME = "<img src=x onerror=alert(1)>"
HOSTILE_ID = '"><script>alert(1)</script>'
HOSTILE_NOTE = '"><script>alert(1)</script><img src=x onerror=alert(2)>'

# Registered before any page script: records CSP violations even where the console says nothing.
WATCH_CSP = """
window.__csp = [];
document.addEventListener('securitypolicyviolation',
  (e) => window.__csp.push(e.violatedDirective + ' ' + e.blockedURI), true);
"""


def require(reason: str | None) -> None:
    """Skip when `reason` says something is missing; fail instead when CI=true."""
    if reason is None:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason} (CI=true, so this must not be skipped)", pytrace=False)
    pytest.skip(reason)


# ---------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    require(reason_chromium_missing())
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = launch(pw)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def pages_db_url(db_url: str) -> str:
    """The database the pages run on: every test runs on SQLite and on PostgreSQL (conftest)."""
    return db_url


@pytest.fixture(scope="module")
def site_template(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Seeded]:
    work = tmp_path_factory.mktemp("pages-browser-template")
    seeded = seed_warehouse(f"sqlite:///{work}/template.db", work, flights=list(two_flights(40)))
    seeded.db.close()
    yield seeded


@dataclass
class Site:
    seeded: Seeded
    url: str
    work: Path

    @property
    def db(self) -> Any:
        return self.seeded.db

    def api(self) -> Any:
        import httpx

        return httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {self.seeded.token}"}, timeout=10)


@pytest.fixture
def site(pages_db_url: str, site_template: Seeded, tmp_path: Path) -> Iterator[Site]:
    """A warehouse with yard y1 (see two_flights) served by uvicorn on 127.0.0.1."""
    seeded = clone_seeded(site_template, pages_db_url) or seed_warehouse(pages_db_url, tmp_path,
                                                                         flights=list(two_flights(40)))
    try:
        with running_server(make_app(seeded)) as url:
            yield Site(seeded, url, tmp_path)
    finally:
        seeded.db.close()


@dataclass
class Tab:
    page: Any
    console: list[tuple[str, str]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    dialogs: list[str] = field(default_factory=list)

    def problems(self) -> list[str]:
        csp = self.page.evaluate("window.__csp || []")
        bad = [f"console {kind}: {text}" for kind, text in self.console if kind in ("error", "warning")]
        bad += [f"page error: {e}" for e in self.errors]
        bad += [f"dialog: {d}" for d in self.dialogs]
        bad += [f"CSP violation: {v}" for v in csp]
        bad += [f"console CSP: {t}" for _, t in self.console if "Content Security Policy" in t]
        return bad

    def assert_clean(self) -> None:
        assert self.problems() == []


@pytest.fixture
def tab(browser: Any, site: Site) -> Iterator[Tab]:
    yield from open_tab(browser, site, {"width": 1280, "height": 800})


def open_tab(browser: Any, site: Site, viewport: dict[str, int]) -> Iterator[Tab]:
    ctx = browser.new_context(viewport=viewport, base_url=site.url)
    ctx.set_default_timeout(10_000)
    ctx.add_init_script(WATCH_CSP)
    page = ctx.new_page()
    t = Tab(page)
    page.on("console", lambda m: t.console.append((m.type, m.text)))
    page.on("pageerror", lambda e: t.errors.append(str(e)))

    def on_dialog(d: Any) -> None:
        t.dialogs.append(f"{d.type}: {d.message}")
        d.dismiss()

    page.on("dialog", on_dialog)
    try:
        yield t
    finally:
        ctx.close()


def sign_in_token(tab: Tab, site: Site, next_path: str = "/") -> None:
    tab.page.goto("/login?next=" + quote(next_path, safe=""))
    tab.page.fill("#token", site.seeded.token)
    tab.page.click("button[value=token]")
    tab.page.wait_for_url(re.compile(re.escape(site.url + next_path.split("?")[0]) + r"(\?.*)?$"))


def wait_map(tab: Tab) -> None:
    tab.page.wait_for_selector("body[data-map-ready='1']", state="attached")


def visible_ids(tab: Tab) -> tuple[list[str], list[str]]:
    """(ids of the visible table rows, ids of the visible map markers)."""
    return tuple(tab.page.evaluate("""([rowSel, mkSel]) => [
        Array.from(document.querySelectorAll(rowSel)).filter(e => !e.hidden).map(e => e.dataset.productId).sort(),
        Array.from(document.querySelectorAll(mkSel)).filter(e => !e.classList.contains('off')
            && getComputedStyle(e).display !== 'none').map(e => e.dataset.productId).sort()]""",
                                   ["#rows tr[data-product-id]", "#mk [data-product-id]"]))


def products(site: Site, yard_id: str = "y1") -> dict[str, dict[str, Any]]:
    with site.api() as api:
        r = api.get(f"/api/v1/yards/{quote(yard_id, safe='')}/products", params={"limit": 1000})
        assert r.status_code == 200, r.text
        return {p["id"]: p for p in r.json()["items"]}


def product(site: Site, pid: str, yard_id: str = "y1") -> dict[str, Any]:
    with site.api() as api:
        r = api.get(f"/api/v1/yards/{quote(yard_id, safe='')}/products/{quote(pid, safe='')}")
        assert r.status_code == 200, r.text
        return r.json()


# ---------------------------------------------------------------- the yard page

def test_yard_page_markers_rows_search_filters_zoom_and_click(tab: Tab, site: Site) -> None:
    from playwright.sync_api import expect

    page = tab.page
    sign_in_token(tab, site, "/yards/y1")
    wait_map(tab)
    truth = products(site)
    ids = sorted(truth)
    assert len(ids) == 41
    rows, markers = visible_ids(tab)
    assert rows == ids and markers == ids  # exactly one marker and one row per product
    assert page.locator("#mk [data-product-id]").count() == 41 and page.locator("#rows tr").count() == 41

    page.fill("#f-q", "p0001")  # search: case-insensitive part of the id
    expected = [i for i in ids if "p0001" in i.lower()]
    assert visible_ids(tab) == (expected, expected) and len(expected) == 10
    assert page.locator("#f-n").inner_text() == "10 of 41 products"
    page.fill("#f-q", "")

    page.select_option("#f-s", "missing")
    missing = sorted(i for i, p in truth.items() if p["status"] == "missing")
    assert visible_ids(tab) == (missing, missing) == (["P00010", "P00011"], ["P00010", "P00011"])
    page.select_option("#f-s", "verify")
    queue = sorted(i for i, p in truth.items() if p["verify"])
    assert visible_ids(tab) == (queue, queue) and "P00005" in queue
    page.select_option("#f-s", "")
    page.fill("#f-max", "2.5")
    low = sorted(i for i, p in truth.items() if p["trust"] <= 2.5)
    assert low and visible_ids(tab) == (low, low)
    page.fill("#f-max", "5")
    page.fill("#f-min", "2")
    high = sorted(i for i, p in truth.items() if p["trust"] >= 2)
    assert len(high) == 40 and visible_ids(tab) == (high, high)
    page.fill("#f-min", "0")
    assert visible_ids(tab) == (ids, ids)

    # Sorting by trust, then back by id.
    page.click("th[data-col=t] button")
    order = page.eval_on_selector_all("#rows tr", "rs => rs.map(r => parseFloat(r.dataset.t))")
    assert order == sorted(order) and page.get_attribute("th[data-col=t]", "aria-sort") == "ascending"
    page.click("th[data-col=t] button")
    assert page.eval_on_selector_all("#rows tr", "rs => rs.map(r => parseFloat(r.dataset.t))") == sorted(order, reverse=True)
    page.click("th[data-col=id] button")
    assert page.eval_on_selector_all("#rows tr", "rs => rs.map(r => r.dataset.productId)") == ids

    # Relations toggle.
    assert page.locator("#rel").is_visible()
    page.uncheck("#relt")
    assert not page.locator("#rel").is_visible()
    page.check("#relt")

    # Zoom with the wheel over a product, then hover (tooltip) and click its marker.
    target = "P00020"
    marker = page.locator(f'#mk [data-product-id="{target}"]')
    box = marker.bounding_box()
    before = page.get_attribute("#ymap", "viewBox")
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.wheel(0, -900)
    expect(page.locator("#ymap")).not_to_have_attribute("viewBox", before)
    zoomed = marker.bounding_box()
    assert zoomed["width"] > box["width"] * 2
    marker.hover()
    assert page.locator(".tip").is_visible()
    assert re.match(rf"{target} · trust \d\.\d", page.locator(".tip").inner_text())
    # A drag pans the map (and is no click).
    vb = page.get_attribute("#ymap", "viewBox")
    page.mouse.move(300, 400)
    page.mouse.down()
    page.mouse.move(360, 430, steps=5)
    page.mouse.up()
    assert page.get_attribute("#ymap", "viewBox") != vb and "/products/" not in page.url
    page.click("[data-zoom=fit]")
    assert page.get_attribute("#ymap", "viewBox") == before
    marker.click()
    page.wait_for_url(f"{site.url}/yards/y1/products/{target}")
    assert page.locator("h1 .qr").inner_text() == target
    wait_map(tab)
    tab.assert_clean()


def test_live_update_shows_an_upload_within_two_seconds(tab: Tab, site: Site) -> None:
    from warehouse.ingest import store_twin

    page = tab.page
    sign_in_token(tab, site, "/yards/y1")
    wait_map(tab)
    assert page.locator("#live.on").count() == 1
    page.click("[data-zoom=in]")
    view = page.get_attribute("#ymap", "viewBox")
    page.fill("#f-q", "LIVE")
    assert visible_ids(tab) == ([], [])
    positions = {**grid_positions(40), "LIVE-1": (20.0, 15.0)}
    del positions["P00010"], positions["P00011"]
    twin = make_twin(Flight(positions, t_s=T0_S + 2 * DAY_S))
    time.sleep(0.3)  # let a poll or two pass first
    t0 = time.monotonic()
    store_twin(site.db, "y1", twin, "drone-2", time.time())
    page.wait_for_selector('#mk [data-product-id="LIVE-1"]', state="attached", timeout=2000)
    took = time.monotonic() - t0
    assert took <= 2.0, took
    page.wait_for_selector('#rows tr[data-product-id="LIVE-1"]', state="attached", timeout=500)
    assert visible_ids(tab) == (["LIVE-1"], ["LIVE-1"])  # the filter still applies to the new layers
    assert page.get_attribute("#ymap", "viewBox") == view  # and the view is kept
    page.fill("#f-q", "")
    assert page.locator("#mk [data-product-id]").count() == 42
    assert "42" in page.locator("#counts").inner_text()
    tab.assert_clean()


# ---------------------------------------------------------------- verifying

def test_a_full_verification_round_with_a_token(tab: Tab, site: Site) -> None:
    page = tab.page
    sign_in_token(tab, site, "/yards/y1/verify")
    queue = page.eval_on_selector_all("li.qi", "ls => ls.map(l => l.dataset.productId)")
    assert sorted(queue) == ["N00001", "P00003", "P00005", "P00010", "P00011"]
    # Nearest first from the dock (south-west corner); a click on the map sorts from there instead.
    assert page.locator("svg.pick .pk").count() == 1
    pick = page.locator("svg.pick").bounding_box()
    page.mouse.click(pick["x"] + pick["width"] * 0.9, pick["y"] + pick["height"] * 0.5)
    page.wait_for_url(re.compile(r"/yards/y1/verify\?x_m=[\d.]+&y_m=-?[\d.]+$"))
    assert page.eval_on_selector_all("li.qi", "ls => ls.map(l => l.dataset.productId)")[0] == "N00001"
    page.goto("/yards/y1/verify")

    page.click('li.qi[data-product-id="P00003"] button[value=confirm]')
    page.wait_for_url(re.compile(r"/yards/y1/verify\?msg=confirmed$"))
    assert "Saved: the product is confirmed" in page.locator("#flash").inner_text()
    page.fill('li.qi[data-product-id="P00010"] textarea', "not at its place, checked row 3")
    page.click('li.qi[data-product-id="P00010"] button[value=missing]')
    page.wait_for_url(re.compile(r"/yards/y1/verify\?msg=marked_missing$"))
    left = page.eval_on_selector_all("li.qi", "ls => ls.map(l => l.dataset.productId)")
    assert sorted(left) == ["N00001", "P00005", "P00011"]

    confirmed, gone = product(site, "P00003"), product(site, "P00010")
    assert confirmed["status"] == "verified" and not confirmed["verify"]
    assert [(v["action"], v["by"]) for v in confirmed["verifications"]] == [("confirm", "op")]
    assert gone["status"] == "missing" and not gone["verify"]
    assert [(v["action"], v["note"]) for v in gone["verifications"]] == [("missing", "not at its place, checked row 3")]

    # A stale form: the product's ETag changes (through the API) while its page is open.
    page.goto("/yards/y1/products/P00005")
    wait_map(tab)
    with site.api() as api:
        tag = api.get("/api/v1/yards/y1/products/P00005").headers["etag"]
        r = api.post("/api/v1/yards/y1/products/P00005/verification", json={"action": "confirm", "note": "api"},
                     headers={"If-Match": tag})
        assert r.status_code == 200, r.text
    page.fill("#note", "should not be saved")
    page.click("button[value=missing]")
    page.wait_for_url(re.compile(r"/yards/y1/products/P00005\?msg=stale$"))
    flash = page.locator("#flash").inner_text()
    assert "This product changed since you opened the page" in flash and "nothing was saved" in flash
    after = product(site, "P00005")
    assert after["status"] == "verified" and [v["note"] for v in after["verifications"]] == ["api"]
    tab.assert_clean()


def test_password_sign_in_and_correcting_a_position_on_the_map(tab: Tab, site: Site) -> None:
    page = tab.page
    page.goto("/yards/y1/products/P00011")
    page.wait_for_url(re.compile(r"/login\?next=%2Fyards%2Fy1%2Fproducts%2FP00011$"))
    page.fill("#name", site.seeded.user)
    page.fill("#password", site.seeded.password)
    page.click("button[value=password]")
    page.wait_for_url(f"{site.url}/yards/y1/products/P00011")
    wait_map(tab)
    before = product(site, "P00011")
    assert before["status"] == "missing"
    pick = page.locator("svg.pick").bounding_box()
    page.mouse.click(pick["x"] + pick["width"] * 0.75, pick["y"] + pick["height"] * 0.5)
    lat, lon = float(page.input_value("#lat")), float(page.input_value("#lon"))
    assert abs(lat - before["lat"]) < 0.001 and abs(lon - before["lon"]) < 0.001 and lon > before["lon"]
    assert page.locator("svg.pick .pk:not(.hide)").count() == 1
    page.fill("#note", "found it two rows east")
    page.click("button[value=correct]")
    page.wait_for_url(re.compile(r"\?msg=corrected$"))
    after = product(site, "P00011")
    assert after["status"] == "verified"
    v = after["verifications"][-1]
    assert v["action"] == "correct" and v["by"] == site.seeded.user and v["note"] == "found it two rows east"
    assert abs(v["lat"] - lat) < 1e-7 and abs(v["lon"] - lon) < 1e-7
    assert after["x_m"] > before["x_m"] + 1.0  # clicked east of it, on a map ±8 m around it
    assert page.locator(".vlist li").first.inner_text().startswith("correct by alice")
    tab.assert_clean()


# ---------------------------------------------------------------- hostile text

def test_hostile_names_ids_and_notes_stay_text(tab: Tab, site: Site) -> None:
    page = tab.page
    add_yard_with(site.seeded, site.work, "evil", HOSTILE_NAME, [Flight({
        HOSTILE_ID: (-10.0, -5.0), "plain": (-8.0, -5.0), "a b/c?d#e": (-6.0, -5.0)},
        trust={HOSTILE_ID: 1.0})], drone="<b>drone</b>")
    sign_in_token(tab, site, "/")
    assert page.get_by_role("link", name=HOSTILE_NAME).count() == 1
    page.get_by_role("link", name=HOSTILE_NAME).click()
    wait_map(tab)
    assert page.locator("h1").first.inner_text().startswith(HOSTILE_NAME)
    assert page.title().startswith(HOSTILE_NAME)
    assert page.locator(f'#mk [data-product-id="{HOSTILE_ID.replace(chr(34), chr(92) + chr(34))}"]').count() == 1
    page.locator("#rows a", has_text=HOSTILE_ID).click()
    page.wait_for_url(f"{site.url}/yards/evil/products/{quote(HOSTILE_ID, safe='')}")
    wait_map(tab)
    assert page.locator("h1 .qr").inner_text() == HOSTILE_ID
    page.fill("#note", HOSTILE_NOTE)
    page.click("button[value=confirm]")
    page.wait_for_url(re.compile(r"\?msg=confirmed$"))
    assert page.locator(".vlist .note").inner_text() == HOSTILE_NOTE
    assert product(site, HOSTILE_ID, "evil")["verifications"][0]["note"] == HOSTILE_NOTE
    page.goto("/yards/evil/verify")
    page.goto("/yards/evil/flights/3")
    assert "<b>drone</b>" in page.locator("h1").inner_text()
    page.goto("/yards/evil/products/" + quote("a b/c?d#e", safe=""))
    assert page.locator("h1 .qr").inner_text() == "a b/c?d#e"
    # Nothing ran: no dialog, no script, no element the payloads would have made.
    assert page.evaluate("document.querySelectorAll('img[src=x], script:not([src])').length") == 0
    assert tab.dialogs == []
    tab.assert_clean()


# ---------------------------------------------------------------- sessions and CSRF

def test_without_a_session_every_page_redirects_and_a_post_without_csrf_is_refused(tab: Tab, site: Site) -> None:
    page = tab.page
    for path in ["/", "/yards/y1", "/yards/y1/verify", "/yards/y1/flights/2", "/yards/y1/products/P00003"]:
        page.goto(path)
        assert page.url == f"{site.url}/login?next={quote(path, safe='')}"
        assert page.locator("#token").is_visible()
    sign_in_token(tab, site, "/yards/y1/products/P00003")
    wait_map(tab)
    # The form without its CSRF field: refused with a 403 page, nothing saved.
    page.evaluate("document.querySelector('form.vform input[name=csrf]').remove()")
    with page.expect_response(lambda r: r.url.endswith("/verify")) as resp:
        page.click("button[value=confirm]")
    assert resp.value.status == 403
    assert "security token" in page.locator("main").inner_text()
    assert product(site, "P00003")["verifications"] == []
    tab.console.clear()  # the 403 itself is logged as a failed resource load
    # Signing out needs the session's CSRF token too, and then the pages are closed again.
    page.goto("/")
    page.click("form.out button")
    page.wait_for_url(f"{site.url}/login?msg=signed_out")
    page.goto("/yards/y1")
    assert page.url.startswith(f"{site.url}/login?next=")
    tab.assert_clean()


# ---------------------------------------------------------------- tablet width, CSP, keyboard

def test_pages_at_tablet_width_have_the_table_reachable_and_no_errors(browser: Any, site: Site) -> None:
    for t in open_tab(browser, site, {"width": 768, "height": 1024}):
        page = t.page
        sign_in_token(t, site, "/")
        for path in ["/", "/yards/y1", "/yards/y1/verify", "/yards/y1/flights/2", "/yards/y1/products/P00003",
                     "/yards/y1/products/P00010"]:
            resp = page.goto(path)
            assert resp.status == 200, path
            csp = resp.headers["content-security-policy"]
            assert "default-src 'self'" in csp and "script-src 'self'" in csp
            page.wait_for_load_state("load")
            if "/products/" in path or path.endswith("/flights/2") or path == "/yards/y1":
                wait_map(t)
            assert page.evaluate("document.documentElement.scrollWidth") <= 768, path
        page.goto("/yards/y1")
        wait_map(t)
        table, mapbox = page.locator("#ptable").bounding_box(), page.locator("#map").bounding_box()
        assert table["y"] >= mapbox["y"] + mapbox["height"]  # the table goes below the map
        assert table["x"] >= 0 and table["x"] + table["width"] <= 768 + 1
        # Keyboard: Tab reaches a product link in the table, which is then visible and focused.
        for _ in range(40):
            page.keyboard.press("Tab")
            if page.evaluate("!!document.activeElement.closest('#rows')"):
                break
        assert page.evaluate("document.activeElement.closest('#rows tr').dataset.productId") == "N00001"
        assert page.evaluate("getComputedStyle(document.activeElement).outlineStyle") != "none"
        page.keyboard.press("Enter")
        page.wait_for_url(f"{site.url}/yards/y1/products/N00001")
        t.assert_clean()
