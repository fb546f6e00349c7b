"""The operator's pages without a browser (Starlette's TestClient): sessions, redirects, CSRF,
escaping in the raw HTML, the cookies' flags and the verification forms' round trips."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import parse_qs, quote, urlsplit

import pytest

from tests.warehouse.pages_fixtures import (
    Seeded,
    add_yard_with,
    clone_seeded,
    make_app,
    seed_warehouse,
    two_flights,
)
from tests.warehouse.twins import Flight

HOSTILE_YARD_ID = "y-'\"<b>&"
HOSTILE_NAME = "<img src=x onerror=alert(1)>"
HOSTILE_ID = '"><script>alert(1)</script>'
ODD_ID = "P 1?x=1#frag/../b'c"
HOSTILE_NOTE = '</textarea>"><script>alert(2)</script><img src=x onerror=alert(3)>'


@pytest.fixture
def pages_db_url(db_url: str) -> str:
    """The database the pages run on: every test runs on SQLite and on PostgreSQL (conftest)."""
    return db_url


def seed_site(db_url: str, work_dir: Path) -> Seeded:
    """Yard y1 (two_flights: moved, missing, new, low trust) and a yard with hostile names and ids."""
    seeded = seed_warehouse(db_url, work_dir, flights=list(two_flights(40)))
    add_yard_with(seeded, work_dir, HOSTILE_YARD_ID, HOSTILE_NAME, [Flight({
        HOSTILE_ID: (-10.0, -5.0), ODD_ID: (-8.0, -5.0), "plain": (-6.0, -5.0)}, trust={ODD_ID: 1.0})])
    return seeded


@pytest.fixture(scope="module")
def site_template(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Seeded]:
    """The site seeded once per module in SQLite; each test gets a copy of its file."""
    work = tmp_path_factory.mktemp("pages-template")
    seeded = seed_site(f"sqlite:///{work}/template.db", work)
    seeded.db.close()
    yield seeded


@pytest.fixture
def site(pages_db_url: str, site_template: Seeded, tmp_path: Path) -> Iterator[Seeded]:
    seeded = clone_seeded(site_template, pages_db_url) or seed_site(pages_db_url, tmp_path)
    try:
        yield seeded
    finally:
        seeded.db.close()


def new_client(seeded: Seeded, base_url: str = "http://127.0.0.1"):
    from fastapi.testclient import TestClient

    return TestClient(make_app(seeded), base_url=base_url, follow_redirects=False)


@pytest.fixture
def anon(site: Seeded) -> Iterator[object]:
    with new_client(site) as c:
        yield c


def login_csrf(client) -> str:
    r = client.get("/login")
    assert r.status_code == 200
    m = re.search(r'name="csrf" value="([^"]+)"', r.text)
    assert m and client.cookies.get("ysw_login_csrf") == m.group(1)
    return m.group(1)


def sign_in(client, seeded: Seeded) -> None:
    r = client.post("/login", data={"csrf": login_csrf(client), "token": seeded.token, "next": "/"})
    assert r.status_code == 303 and r.headers["location"] == "/", r.text


@pytest.fixture
def op(site: Seeded) -> Iterator[object]:
    """A client signed in with the operator's token."""
    with new_client(site) as c:
        sign_in(c, site)
        yield c


def session_csrf(html: str) -> str:
    m = re.search(r'<input type="hidden" name="csrf" value="([^"]+)">', html)
    assert m
    return m.group(1)


def hidden(html: str, name: str) -> str:
    m = re.search(rf'<input type="hidden" name="{name}" value="([^"]*)">', html)
    assert m, name
    return m.group(1).replace("&#34;", '"')


def product_path(yard_id: str, pid: str) -> str:
    return f"/yards/{quote(yard_id, safe='')}/products/{quote(pid, safe='')}"


def api_product(client, seeded: Seeded, yard_id: str, pid: str) -> dict:
    r = client.get(f"/api/v1/yards/{quote(yard_id, safe='')}/products/{quote(pid, safe='')}",
                   headers={"Authorization": f"Bearer {seeded.token}"})
    assert r.status_code == 200, r.text
    return r.json()


# ---------------------------------------------------------------- sessions and redirects

PAGES = ["/", "/yards/y1", "/yards/y1/fragment", "/yards/y1/verify", "/yards/y1/verify?x_m=1&y_m=2",
         "/yards/y1/flights/1", "/yards/y1/products/P00001", product_path(HOSTILE_YARD_ID, HOSTILE_ID)]


@pytest.mark.parametrize("path", PAGES)
def test_every_page_without_a_session_redirects_to_the_login(anon, path: str) -> None:
    r = anon.get(path, headers={"Accept": "text/html"})
    assert r.status_code == 303
    assert r.headers["location"] == "/login?next=" + quote(path, safe="")


def test_an_expired_or_unknown_session_redirects_too(anon) -> None:
    anon.cookies.set("ysw_session", "not-a-session")
    r = anon.get("/yards/y1")
    assert r.status_code == 303 and r.headers["location"] == "/login?next=%2Fyards%2Fy1"


def test_token_sign_in_sets_a_strict_httponly_session_cookie_and_follows_next(anon, site) -> None:
    csrf = login_csrf(anon)
    r = anon.post("/login", data={"csrf": csrf, "token": site.token, "next": "/yards/y1/verify?x_m=1"})
    assert r.status_code == 303 and r.headers["location"] == "/yards/y1/verify?x_m=1"
    cookies = r.headers.get_list("set-cookie")
    session = next(c for c in cookies if c.startswith("ysw_session="))
    flags = [f.strip().lower() for f in session.split(";")]
    assert "httponly" in flags and "samesite=strict" in flags and "path=/" in flags
    assert "secure" not in flags  # plain HTTP here
    assert any(c.startswith("ysw_login_csrf=") and "max-age=0" in c.lower() for c in cookies)
    assert anon.get("/yards/y1").status_code == 200


def test_cookies_are_secure_over_https(site) -> None:
    with new_client(site, base_url="https://warehouse.example") as c:
        r = c.get("/login")
        login_cookie = next(x for x in r.headers.get_list("set-cookie") if x.startswith("ysw_login_csrf="))
        assert "secure" in [f.strip().lower() for f in login_cookie.split(";")]
        csrf = re.search(r'name="csrf" value="([^"]+)"', r.text).group(1)
        r = c.post("/login", data={"csrf": csrf, "token": site.token})
        session = next(x for x in r.headers.get_list("set-cookie") if x.startswith("ysw_session="))
        flags = [f.strip().lower() for f in session.split(";")]
        assert {"secure", "httponly", "samesite=strict", "path=/"} <= set(flags)


def test_password_sign_in(anon, site) -> None:
    r = anon.post("/login", data={"csrf": login_csrf(anon), "name": site.user, "password": site.password,
                                  "next": "/yards/y1"})
    assert r.status_code == 303 and r.headers["location"] == "/yards/y1"
    assert anon.get("/").status_code == 200


@pytest.mark.parametrize(("form", "code"), [
    ({"token": "ysw_wrong"}, "login_failed"),
    ({"name": "alice", "password": "wrong password"}, "login_failed"),
    ({"name": "nobody", "password": "whatever123"}, "login_failed"),
    ({}, "login_empty"),
    ("drone", "login_role"),
])
def test_failed_sign_in_comes_back_with_a_fixed_message(anon, site, form, code: str) -> None:
    data = {"token": site.drone_token} if form == "drone" else form
    r = anon.post("/login", data={"csrf": login_csrf(anon), "next": "/yards/y1", **data})
    assert r.status_code == 303
    assert r.headers["location"] == f"/login?next=%2Fyards%2Fy1&msg={code}"
    assert not any(c.startswith("ysw_session=") for c in r.headers.get_list("set-cookie"))
    page = anon.get(r.headers["location"])
    assert "Sign-in failed" in page.text or "not an operator" in page.text or "Enter an operator token" in page.text


@pytest.mark.parametrize("target", ["//evil.example/x", "https://evil.example/", "/\\evil.example", "javascript:alert(1)",
                                    "", "/ok\r\nSet-Cookie: x=1"])
def test_next_is_only_ever_a_local_path(anon, site, target: str) -> None:
    r = anon.post("/login", data={"csrf": login_csrf(anon), "token": site.token, "next": target})
    assert r.status_code == 303 and r.headers["location"] == "/"


def test_the_login_form_needs_its_double_submit_token(anon, site) -> None:
    login_csrf(anon)
    r = anon.post("/login", data={"csrf": "forged", "token": site.token})
    assert r.status_code == 403 and "security token" in r.text
    anon.cookies.clear()
    r = anon.post("/login", data={"csrf": "anything", "token": site.token})
    assert r.status_code == 403
    assert not any(c.startswith("ysw_session=") for c in r.headers.get_list("set-cookie"))


def test_logout_needs_csrf_and_closes_the_session(op) -> None:
    page = op.get("/")
    assert op.post("/logout", data={}).status_code == 403
    assert op.post("/logout", data={"csrf": "wrong"}).status_code == 403
    assert op.get("/").status_code == 200
    r = op.post("/logout", data={"csrf": session_csrf(page.text)})
    assert r.status_code == 303 and r.headers["location"] == "/login?msg=signed_out"
    cleared = next(c for c in r.headers.get_list("set-cookie") if c.startswith("ysw_session="))
    assert "max-age=0" in cleared.lower()
    op.cookies.clear()
    assert op.get("/").status_code == 303


def test_a_post_without_a_session_redirects_to_the_login(anon) -> None:
    r = anon.post("/yards/y1/products/P00001/verify", data={"action": "confirm", "etag": '"1"', "csrf": "x"})
    assert r.status_code == 303 and r.headers["location"] == "/login"


# ---------------------------------------------------------------- verification forms

def test_a_verification_without_the_csrf_token_is_refused_and_saves_nothing(op, site) -> None:
    before = api_product(op, site, "y1", "P00003")
    for csrf in (None, "", "forged"):
        data = {"action": "confirm", "etag": before["etag"], **({"csrf": csrf} if csrf is not None else {})}
        r = op.post("/yards/y1/products/P00003/verify", data=data, headers={"Accept": "application/json"})
        assert r.status_code == 403 and r.headers["content-type"].startswith("text/html")
        assert "security token" in r.text
    after = api_product(op, site, "y1", "P00003")
    assert after["verifications"] == [] and after["etag"] == before["etag"] and after["status"] == "moved"


def test_confirm_then_a_stale_form_says_so_and_saves_nothing(op, site) -> None:
    page = op.get("/yards/y1/products/P00003")
    assert page.status_code == 200
    csrf, tag = session_csrf(page.text), hidden(page.text, "etag")
    assert tag == api_product(op, site, "y1", "P00003")["etag"]
    r = op.post("/yards/y1/products/P00003/verify", data={"csrf": csrf, "etag": tag, "action": "confirm",
                                                         "note": "seen it", "back": "product"})
    assert r.status_code == 303 and r.headers["location"] == "/yards/y1/products/P00003?msg=confirmed"
    p = api_product(op, site, "y1", "P00003")
    assert p["status"] == "verified" and [v["action"] for v in p["verifications"]] == ["confirm"]
    assert p["verifications"][0]["by"] == "op" and p["verifications"][0]["note"] == "seen it"
    # The same form again: its ETag is the old one now.
    r = op.post("/yards/y1/products/P00003/verify", data={"csrf": csrf, "etag": tag, "action": "missing"})
    assert r.status_code == 303 and r.headers["location"] == "/yards/y1/products/P00003?msg=stale"
    p2 = api_product(op, site, "y1", "P00003")
    assert p2["status"] == "verified" and len(p2["verifications"]) == 1 and p2["etag"] == p["etag"]
    shown = op.get(r.headers["location"]).text
    assert "This product changed since you opened the page" in shown and "nothing was saved" in shown
    # A wildcard is no tag a page ever renders: refused as stale.
    r = op.post("/yards/y1/products/P00003/verify", data={"csrf": csrf, "etag": "*", "action": "missing"})
    assert r.headers["location"].endswith("?msg=stale")
    assert len(api_product(op, site, "y1", "P00003")["verifications"]) == 1


def test_correcting_the_position_needs_lat_lon_and_moves_the_product(op, site) -> None:
    page = op.get("/yards/y1/products/P00005").text
    csrf, tag = session_csrf(page), hidden(page, "etag")
    r = op.post("/yards/y1/products/P00005/verify", data={"csrf": csrf, "etag": tag, "action": "correct"})
    assert r.headers["location"].endswith("?msg=position")
    before = api_product(op, site, "y1", "P00005")
    assert before["verifications"] == []
    lat, lon = before["lat"] + 0.00002, before["lon"] + 0.00003
    r = op.post("/yards/y1/products/P00005/verify", data={"csrf": csrf, "etag": tag, "action": "correct",
                                                         "lat": f"{lat:.8f}", "lon": f"{lon:.8f}"})
    assert r.headers["location"].endswith("?msg=corrected")
    after = api_product(op, site, "y1", "P00005")
    assert after["status"] == "verified" and after["verifications"][0]["action"] == "correct"
    assert abs(after["lat"] - lat) < 1e-6 and abs(after["lon"] - lon) < 1e-6
    assert abs(after["y_m"] - before["y_m"] - 2.22) < 0.05


def test_queue_forms_come_back_to_the_queue_at_the_same_point(op, site) -> None:
    page = op.get("/yards/y1/verify?x_m=12.5&y_m=-3").text
    m = re.search(r'<li class="card qi" data-product-id="([^"]+)">(.*?)</form>', page, re.DOTALL)
    assert m
    pid, item = m.group(1), m.group(2)
    assert 'name="bx" value="12.5"' in item and 'name="by" value="-3.0"' in item
    r = op.post(f"/yards/y1/products/{quote(pid, safe='')}/verify", data={
        "csrf": session_csrf(page), "etag": hidden(item, "etag"), "action": "confirm", "back": "queue",
        "bx": "12.5", "by": "-3.0"})
    assert r.status_code == 303
    u = urlsplit(r.headers["location"])
    assert u.path == "/yards/y1/verify" and parse_qs(u.query) == {"x_m": ["12.5"], "y_m": ["-3.0"], "msg": ["confirmed"]}
    assert api_product(op, site, "y1", pid)["status"] == "verified"
    assert f'data-product-id="{pid}"' not in op.get(r.headers["location"]).text


def test_queue_is_nearest_first_from_the_point_or_the_dock(op) -> None:
    def order(html: str) -> list[str]:
        return re.findall(r'<li class="card qi" data-product-id="([^"]+)">', html)

    from_dock = order(op.get("/yards/y1/verify").text)
    assert sorted(from_dock) == ["N00001", "P00003", "P00005", "P00010", "P00011"]
    near_new = order(op.get("/yards/y1/verify?x_m=-44&y_m=-35").text)
    assert near_new[0] == "P00003" and sorted(near_new) == sorted(from_dock)


def test_unknown_message_codes_show_nothing(op) -> None:
    html = op.get("/yards/y1/products/P00001?msg=%3Cscript%3Ealert(1)%3C/script%3E").text
    assert 'class="flash' not in html and "<script>alert" not in html and "&lt;script&gt;" not in html


# ---------------------------------------------------------------- escaping and the CSP

INLINE = [
    (re.compile(r"<script(?![^>]*\bsrc=)[^>]*>", re.IGNORECASE), "an inline <script>"),
    (re.compile(r"<[a-zA-Z][^>]*\sstyle\s*=", re.IGNORECASE), "a style= attribute"),
    (re.compile(r"<[a-zA-Z][^>]*\son[a-z]+\s*=", re.IGNORECASE), "an on*= handler"),
    (re.compile(r"<style", re.IGNORECASE), "a <style> element"),
    (re.compile(r"javascript:", re.IGNORECASE), "a javascript: URL"),
]


def assert_clean(html: str) -> None:
    for pattern, what in INLINE:
        m = pattern.search(html)
        assert m is None, f"{what}: {html[max(0, m.start() - 80):m.end() + 80]!r}"


def test_hostile_names_ids_and_notes_are_escaped_everywhere(op, site) -> None:
    y = quote(HOSTILE_YARD_ID, safe="")
    page = op.get(product_path(HOSTILE_YARD_ID, HOSTILE_ID))
    assert page.status_code == 200
    r = op.post(product_path(HOSTILE_YARD_ID, HOSTILE_ID) + "/verify", data={
        "csrf": session_csrf(page.text), "etag": hidden(page.text, "etag"), "action": "confirm",
        "note": HOSTILE_NOTE})
    assert r.headers["location"] == product_path(HOSTILE_YARD_ID, HOSTILE_ID) + "?msg=confirmed"
    flights = [f["id"] for f in op.get(f"/api/v1/yards/{y}/flights",
                                       headers={"Authorization": f"Bearer {site.token}"}).json()["items"]]
    for path in ["/", f"/yards/{y}", f"/yards/{y}/fragment", f"/yards/{y}/verify", f"/yards/{y}/flights/{flights[0]}",
                 product_path(HOSTILE_YARD_ID, HOSTILE_ID), product_path(HOSTILE_YARD_ID, ODD_ID)]:
        html = op.get(path).text
        assert op.get(path).status_code == 200, path
        assert_clean(html)
        for raw in (HOSTILE_NAME, HOSTILE_ID, HOSTILE_NOTE, HOSTILE_YARD_ID, "<img", "<b>"):
            assert raw not in html, (path, raw)
        if path != f"/yards/{y}/fragment":
            assert "&lt;img src=x onerror=alert(1)&gt;" in html, path  # the yard's name, shown literally
    product = op.get(product_path(HOSTILE_YARD_ID, HOSTILE_ID)).text
    assert '<code class="qr">&#34;&gt;&lt;script&gt;alert(1)&lt;/script&gt;</code>' in product
    assert "&lt;/textarea&gt;&#34;&gt;&lt;script&gt;alert(2)&lt;/script&gt;&lt;img src=x onerror=alert(3)&gt;" in product
    yard = op.get(f"/yards/{y}").text
    encoded = quote(HOSTILE_ID, safe="")
    assert f'href="/yards/{y}/products/{encoded}"' in yard
    assert 'data-product-id="&#34;&gt;&lt;script&gt;alert(1)&lt;/script&gt;"' in yard
    odd = op.get(product_path(HOSTILE_YARD_ID, ODD_ID)).text
    assert "<code class=\"qr\">P 1?x=1#frag/../b&#39;c</code>" in odd


def test_pages_carry_the_csp_and_no_inline_code(op) -> None:
    for path in PAGES[:-1] + ["/login"]:
        r = op.get(path)
        assert r.status_code == 200, path
        csp = r.headers["content-security-policy"]
        assert "script-src 'self'" in csp and "style-src 'self'" in csp and "unsafe-inline" not in csp
        assert r.headers["x-content-type-options"] == "nosniff"
        assert_clean(r.text)


def test_error_pages_are_html_and_escaped(op) -> None:
    r = op.get("/yards/" + quote("<b>nope", safe=""))
    assert r.status_code == 404 and r.headers["content-type"].startswith("text/html")
    assert "unknown yard" in r.text and "<b>nope" not in r.text
    r = op.get("/yards/y1/products/" + quote(HOSTILE_ID, safe=""), headers={"Accept": "text/html"})
    assert r.status_code == 404 and "unknown product" in r.text
    r = op.get("/yards/y1/flights/not-a-number")
    assert r.status_code == 400 and r.headers["content-type"].startswith("text/html")

    from starlette.requests import Request

    from warehouse.web.pages import error_page, wants_html

    req = Request({"type": "http", "method": "GET", "path": "/x", "headers": [(b"accept", b"text/html")],
                   "query_string": b""})
    assert wants_html(req)
    page = error_page(req, 418, HOSTILE_NOTE)
    body = page.body.decode()
    assert page.status_code == 418 and HOSTILE_NOTE not in body and "&lt;script&gt;alert(2)" in body
    assert not wants_html(Request({"type": "http", "method": "GET", "path": "/api/v1/yards",
                                   "headers": [(b"accept", b"text/html")], "query_string": b""}))


# ---------------------------------------------------------------- what the pages show

def test_yard_page_has_one_marker_and_one_row_per_product(op, site) -> None:
    html = op.get("/yards/y1").text
    markers = re.findall(r'<use href="#k-\w+" class="t\d" x="[-\d.]+" y="[-\d.]+" data-product-id="([^"]+)"/>', html)
    rows = re.findall(r'<tr data-product-id="([^"]+)"', html)
    items = op.get("/api/v1/yards/y1/products?limit=1000", headers={"Authorization": f"Bearer {site.token}"}).json()
    ids = sorted(p["id"] for p in items["items"])
    assert len(ids) == 41 and sorted(markers) == ids and sorted(rows) == ids
    m = re.search(r'data-last-event="(\d+)"', html)
    assert m and int(m.group(1)) > 0
    frag = op.get("/yards/y1/fragment").text
    assert sorted(re.findall(r'<use href="#k-\w+" class="t\d" x="[-\d.]+" y="[-\d.]+" data-product-id="([^"]+)"/>', frag)) == ids
    assert f'data-last-event="{m.group(1)}"' in frag


def test_flight_page_lists_what_changed(op) -> None:
    html = op.get("/yards/y1/flights/2").text
    assert re.search(r'data-product-id="P00003" data-change="moved"', html)
    assert re.search(r'data-product-id="N00001" data-change="appeared"', html)
    assert len(re.findall(r'data-change="missing"', html)) == 2
    assert "drone-1" in html and 'class="seen"' in html


def test_static_assets_are_served_and_packaged() -> None:
    from warehouse.web import pages

    names = {p.name for p in pages.STATIC.iterdir()}
    assert {"app.js", "app.css", "favicon.svg"} <= names
    assert all(p.is_file() for p in pages.STATIC.iterdir()), "package data is flat: web/static/*"
    assert all(p.is_file() for p in pages.TEMPLATES.iterdir()), "package data is flat: web/templates/*.html"
    assert all(p.suffix == ".html" for p in pages.TEMPLATES.iterdir())


def test_the_yard_page_of_1000_products_stays_small(pages_db_url, tmp_path) -> None:
    from tests.warehouse.twins import grid_positions

    seeded = seed_warehouse(pages_db_url, tmp_path, flights=[Flight(grid_positions(1000), relations_k=2)])
    try:
        with new_client(seeded) as c:
            sign_in(c, seeded)
            r = c.get("/yards/y1", headers={"Accept-Encoding": "identity"})
        assert r.status_code == 200
        assert len(r.content) < 700_000, len(r.content)
        assert r.text.count('<tr data-product-id=') == 1000 and r.text.count(' data-product-id=') == 2000
    finally:
        seeded.db.close()


def test_flight_labels_of_a_product_that_stayed_put_are_merged() -> None:
    from warehouse.web.pages import flight_labels

    assert flight_labels([(0.0, 0.0, 1), (0.01, 0.0, 2), (4.0, 0.0, 3)], 0.05) == ["", "#1, #2", "#3"]
    assert flight_labels([], 1.0) == []
