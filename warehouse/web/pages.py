"""The operator's pages: server-rendered HTML (Jinja2, autoescaped), SVG maps, a little JS of our own.

Routes (all but /login need a web session; without one a page answers 303 → /login?next=...):

  GET  /                                         the yards
  GET  /yards/{yard_id}                          the yard map + product table (live: see static/app.js)
  GET  /yards/{yard_id}/fragment                 the map's markers, relations and the table rows, for the live update
  GET  /yards/{yard_id}/products/{product_id}    one product and the verification form
  POST /yards/{yard_id}/products/{product_id}/verify   a verification (303 back with ?msg=CODE)
  GET  /yards/{yard_id}/flights/{flight_id}      one flight: seen area, what moved, appeared, went missing
  GET  /yards/{yard_id}/verify                   the verification queue, nearest first from ?x_m=&y_m= or the dock
  GET  /login, POST /login, POST /logout

Security:

* Hostile text (yard names, product ids = QR text, notes, drone names) reaches the HTML only
  through Jinja2's autoescaping, and reaches the scripts only through data- attributes or
  fetched JSON. URLs are built with ``quote(…, safe="")`` (ids may hold '/', '?', '#', quotes).
  The CSP (warehouse/api/app.py) forbids inline scripts and styles: the JS and CSS live in static/.
* Pages read the session cookie (`SESSION_COOKIE`: HttpOnly, SameSite=Strict, Path=/, Secure
  over HTTPS). Every POST made with a session carries the session's CSRF token in the hidden
  field ``csrf`` (a synchroniser token, checked by the `form_user` dependency).
* The sign-in form has no session yet. It is protected by a double-submit cookie: GET /login
  sets a random pre-session token in the cookie `LOGIN_CSRF_COOKIE` (HttpOnly, SameSite=Strict,
  Path=/login) and in the form's hidden ``csrf`` field; POST /login accepts only when both are
  equal. A cross-site page can neither read the cookie nor make the browser send it (Strict), so
  it cannot sign a victim in to an attacker's account (login CSRF).
* Messages after a redirect travel as fixed codes (``?msg=stale``) mapped to fixed texts here:
  no user text in URLs. `next` after sign-in must be a local path ("/…", not "//…").
"""

from __future__ import annotations

import datetime as dt
import hashlib
import http
import math
import re
import secrets
from collections.abc import Callable, Coroutine, Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache, lru_cache
from pathlib import Path
from typing import Annotated, Any, NamedTuple
from urllib.parse import quote, urlencode

import jinja2
import numpy as np
import sqlalchemy as sa
from fastapi import APIRouter, Depends, FastAPI, Form, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles

from warehouse import read, tables
from warehouse.api.deps import DB, SESSION_COOKIE, now_s
from warehouse.auth import (
    SESSION_LIFETIME_S,
    Principal,
    close_session,
    csrf_ok,
    open_session,
    password_principal,
    session_principal,
    token_principal,
)
from warehouse.errors import (
    BadInput,
    PreconditionFailed,
    PreconditionRequired,
    Unauthorized,
    WarehouseError,
)
from warehouse.rules import ACTIONS
from warehouse.verify import MAX_NOTE_CHARS, apply_verification
from yardcore.geodesy import LocalFrame

HERE = Path(__file__).resolve().parent
STATIC = HERE / "static"
TEMPLATES = HERE / "templates"
LOGIN_CSRF_COOKIE = "ysw_login_csrf"
LOGIN_CSRF_MAX_AGE_S = 3600
QUEUE_PAGE = 100
NEIGHBOURHOOD_M = 8.0  # half the side of the product page's "correct the position" map, at least

# ---------------------------------------------------------------- messages (codes in URLs, texts here)

MESSAGES: dict[str, tuple[str, str]] = {
    "confirmed": ("ok", "Saved: the product is confirmed at its position."),
    "corrected": ("ok", "Saved: the product's position is corrected."),
    "marked_missing": ("ok", "Saved: the product is marked missing."),
    "rejected": ("ok", "Saved: the id is rejected."),
    "stale": ("error", "This product changed since you opened the page (a flight or another operator updated "
                       "it); nothing was saved. Check its current state below and verify again."),
    "position": ("error", "To correct the position, click its place on the map or enter latitude and "
                          "longitude; nothing was saved."),
    "note_long": ("error", f"The note is longer than {MAX_NOTE_CHARS} characters; nothing was saved."),
    "bad_action": ("error", "That action is not one of confirm, correct, missing or reject; nothing was saved."),
    "invalid": ("error", "The verification was not accepted; nothing was saved."),
    "signed_out": ("ok", "You are signed out."),
    "login_failed": ("error", "Sign-in failed: the token, or the name and password, are not valid."),
    "login_role": ("error", "That token is not an operator's token: only operators sign in here."),
    "login_empty": ("error", "Enter an operator token, or a name and a password."),
}
ACTION_DONE = {"confirm": "confirmed", "correct": "corrected", "missing": "marked_missing", "reject": "rejected"}
CSRF_REFUSED = ("The form was refused: its security token is missing or out of date. "
                "Go back, reload the page and try again.")

STATUS_LABELS = {"new": "new", "ok": "ok", "moved": "moved", "missing": "missing", "verified": "verified",
                 "rejected": "rejected"}
STATUS_SYMBOL = {"ok": "o", "new": "n", "moved": "m", "missing": "x", "verified": "c", "rejected": "r"}
REASON_LABELS = {"missing": "missing", "two_places": "seen in two places", "moved": "moved",
                 "relation_conflict": "relation contradicted", "low_trust": "low trust"}
TRUST_BUCKETS = ("0–1", "1–2", "2–3", "3–4", "4–5")
DIRECTION_ARROWS = {"UP": "↑", "UP-RIGHT": "↗", "RIGHT": "→", "DOWN-RIGHT": "↘", "DOWN": "↓",
                    "DOWN-LEFT": "↙", "LEFT": "←", "UP-LEFT": "↖", "SAME": "•"}


# ---------------------------------------------------------------- small helpers

_UNRESERVED = re.compile(r"[A-Za-z0-9_.~-]*\Z")


def q(text: Any) -> str:
    """One URL path segment or query value: everything but unreserved characters percent-encoded."""
    s = str(text)
    return s if _UNRESERVED.match(s) else quote(s, safe="")


def yard_url(yard_id: str) -> str:
    return f"/yards/{q(yard_id)}"


def product_url(yard_id: str, product_id: str) -> str:
    return f"/yards/{q(yard_id)}/products/{q(product_id)}"


def flight_url(yard_id: str, flight_id: int) -> str:
    return f"/yards/{q(yard_id)}/flights/{int(flight_id)}"


def f2(v: float) -> str:
    """A coordinate for SVG: at most 2 decimals, no trailing zeros."""
    s = f"{v:.2f}"
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def when(iso: str | None) -> str:
    """'2025-12-07T09:33:20.000Z' → '2025-12-07 09:33'."""
    if not iso:
        return "—"
    return f"{iso[:10]} {iso[11:16]}"


def trust_bucket(trust: float | None) -> int:
    if trust is None or not math.isfinite(trust):
        return 0
    return min(4, max(0, int(trust)))


def safe_next(target: str | None) -> str:
    """`target` when it is a local path ("/…" but not "//…" or "/\\…"), else "/"."""
    if not target or not target.startswith("/") or target.startswith("//") or "\\" in target:
        return "/"
    if any(ord(c) < 0x21 or ord(c) == 0x7F for c in target):
        return "/"
    return target


def request_target(request: Request) -> str:
    """The path and query the client asked for, still percent-encoded (ids may hold '/' or '?')."""
    raw = request.scope.get("raw_path")
    path = raw.decode("latin-1") if raw else quote(request.url.path)
    query = request.url.query
    return path + ("?" + query if query else "")


def login_url(next_target: str | None = None, msg: str | None = None) -> str:
    params = {}
    if next_target:
        params["next"] = next_target
    if msg:
        params["msg"] = msg
    return "/login" + ("?" + urlencode(params, quote_via=quote) if params else "")


def flash(code: str | None) -> dict[str, str] | None:
    if not code or code not in MESSAGES:
        return None
    kind, text = MESSAGES[code]
    return {"kind": kind, "text": text}


def secure_cookies(request: Request) -> bool:
    settings = getattr(request.app.state, "settings", None)
    forced = getattr(settings, "session_secure", None)
    return bool(forced) if forced is not None else request.url.scheme == "https"


def parse_float(text: str | None) -> float | None:
    if text is None or not str(text).strip():
        return None
    try:
        v = float(str(text).strip())
    except ValueError:
        return None
    return v if math.isfinite(v) else None


# ---------------------------------------------------------------- templates

@cache
def _static_version(name: str, mtime_ns: int) -> str:
    return hashlib.sha256((STATIC / name).read_bytes()).hexdigest()[:10]


def static_url(name: str) -> str:
    """/static/NAME?v=HASH, so a changed asset is fetched again."""
    try:
        version = _static_version(name, (STATIC / name).stat().st_mtime_ns)
    except OSError:
        return f"/static/{q(name)}"
    return f"/static/{q(name)}?v={version}"


ENV = jinja2.Environment(
    loader=jinja2.FileSystemLoader(TEMPLATES),
    autoescape=jinja2.select_autoescape(enabled_extensions=("html",), default_for_string=True, default=True),
    undefined=jinja2.StrictUndefined,
    trim_blocks=True,
    lstrip_blocks=True,
)
ENV.globals.update(static=static_url, q=q, yard_url=yard_url, product_url=product_url, flight_url=flight_url,
                   f2=f2, when=when, trust_bucket=trust_bucket, STATUS_LABELS=STATUS_LABELS,
                   REASON_LABELS=REASON_LABELS, TRUST_BUCKETS=TRUST_BUCKETS, ARROWS=DIRECTION_ARROWS,
                   MAX_NOTE_CHARS=MAX_NOTE_CHARS)
ENV.filters["when"] = when
ENV.filters["f2"] = f2


def render(name: str, status: int = 200, headers: Mapping[str, str] | None = None, **context: Any) -> HTMLResponse:
    context.setdefault("who", None)
    context.setdefault("flash", None)
    body = ENV.get_template(name).render(**context)
    out = HTMLResponse(body, status_code=status, headers=dict(headers or {}))
    out.headers.setdefault("Cache-Control", "no-store")
    return out


# ---------------------------------------------------------------- the four names app.py imports

def wants_html(request: Request) -> bool:
    return not request.url.path.startswith("/api/") and "text/html" in request.headers.get("accept", "")


def error_page(request: Request, status: int, message: str) -> HTMLResponse:
    """A small page for an error: the status, its phrase and `message` (escaped)."""
    try:
        phrase = http.HTTPStatus(status).phrase
    except ValueError:
        phrase = "Error"
    try:
        return render("error.html", status=status, code=status, phrase=phrase, message=message)
    except jinja2.TemplateError:  # never let the error page itself fail
        import html

        return HTMLResponse(f"<!doctype html><title>{status}</title><p>{html.escape(message)}</p>",
                            status_code=status)


class _Static(StaticFiles):
    """Static files with a cache lifetime (the pages link them with a content hash, `static_url`)."""

    async def get_response(self, path: str, scope: Any) -> Response:
        response = await super().get_response(path, scope)
        if response.status_code == 200:
            response.headers.setdefault("Cache-Control", "public, max-age=86400")
        return response


def mount_static(app: FastAPI) -> None:
    app.mount("/static", _Static(directory=STATIC), name="static")


# ---------------------------------------------------------------- sessions and CSRF as dependencies

class LoginRequired(Exception):
    """No valid session: the page answers 303 to the sign-in page, which comes back to `next`."""

    def __init__(self, next_target: str | None) -> None:
        super().__init__(next_target)
        self.next_target = next_target


class CsrfRefused(Exception):
    """A POST without the session's (or the sign-in form's) CSRF token: a 403 page."""


def page_user(request: Request, db: DB) -> Principal:
    """The signed-in operator (with the session's CSRF token), else LoginRequired."""
    cookie = request.cookies.get(SESSION_COOKIE)
    if cookie:
        with db.read() as conn:
            who = session_principal(conn, cookie, now_s())
        if who is not None and who.role == "operator":
            return who
    # After signing in, a GET comes back to where it was; a POST's target is no page to show.
    raise LoginRequired(request_target(request) if request.method in ("GET", "HEAD") else None)


User = Annotated[Principal, Depends(page_user)]


def form_user(who: User, csrf: Annotated[str, Form()] = "") -> Principal:
    """The signed-in operator of a POST whose hidden `csrf` field matches the session's token."""
    if not csrf_ok(who.csrf, csrf):
        raise CsrfRefused()
    return who


FormUser = Annotated[Principal, Depends(form_user)]


class PageRoute(APIRoute):
    """A page: a missing session redirects to the sign-in page, a refused CSRF token and every
    warehouse or request error answer with an HTML error page (whatever the Accept header)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def run(request: Request) -> Response:
            try:
                return await handler(request)
            except LoginRequired as exc:
                return RedirectResponse(login_url(exc.next_target), status_code=303)
            except CsrfRefused:
                return error_page(request, 403, CSRF_REFUSED)
            except WarehouseError as exc:
                return error_page(request, exc.http_status, exc.message)
            except RequestValidationError as exc:
                first = exc.errors()[0] if exc.errors() else {}
                where = ".".join(str(p) for p in first.get("loc", ())[1:]) or "request"
                return error_page(request, 400, f"The address or form is not valid ({where}: {first.get('msg')}).")

        return run


router = APIRouter(route_class=PageRoute, include_in_schema=False)


# ---------------------------------------------------------------- geometry: the yard in local metres, SVG y = −north

@lru_cache(maxsize=64)
def frame_for(origin_lat: float, origin_lon: float) -> LocalFrame:
    return LocalFrame(origin_lat, origin_lon)


def _ring_d(frame: LocalFrame, ring: Sequence[Sequence[float]]) -> tuple[str, list[float], list[float]]:
    arr = np.asarray(ring, dtype=float)
    if arr.ndim != 2 or len(arr) < 3:
        return "", [], []
    xs, ys = frame.to_local(arr[:, 0], arr[:, 1])
    xs_l, ys_l = [float(v) for v in np.atleast_1d(xs)], [float(v) for v in np.atleast_1d(ys)]
    pts = [f"{f2(x)} {f2(-y)}" for x, y in zip(xs_l, ys_l)]
    return "M" + "L".join(pts) + "Z", xs_l, ys_l


def geometry_d(frame: LocalFrame, geometry: Mapping[str, Any] | None) -> tuple[str, list[float], list[float]]:
    """An SVG path (local metres) for a GeoJSON Polygon or MultiPolygon in WGS84, and its xs, ys."""
    if not geometry:
        return "", [], []
    kind, coords = geometry.get("type"), geometry.get("coordinates") or []
    polys = [coords] if kind == "Polygon" else coords if kind == "MultiPolygon" else []
    parts, xs, ys = [], [], []
    for poly in polys:
        for ring in poly:
            d, rx, ry = _ring_d(frame, ring)
            if d:
                parts.append(d)
                xs += rx
                ys += ry
    return "".join(parts), xs, ys


@dataclass
class YardMap:
    """The outline of a yard in local metres, ready for SVG."""

    frame: LocalFrame
    yard_d: str
    nofly_d: list[str]
    dock: tuple[float, float] | None  # local metres (x east, y north)
    minx: float
    miny: float
    maxx: float
    maxy: float

    def extend(self, xs: Iterable[float], ys: Iterable[float]) -> None:
        xs, ys = list(xs), list(ys)
        if xs:
            self.minx, self.maxx = min(self.minx, *xs), max(self.maxx, *xs)
        if ys:
            self.miny, self.maxy = min(self.miny, *ys), max(self.maxy, *ys)

    def viewbox(self, pad_frac: float = 0.04, min_size: float = 10.0) -> str:
        w, h = max(self.maxx - self.minx, min_size), max(self.maxy - self.miny, min_size)
        cx, cy = (self.minx + self.maxx) / 2, (self.miny + self.maxy) / 2
        pad = pad_frac * max(w, h)
        w, h = w + 2 * pad, h + 2 * pad
        return f"{f2(cx - w / 2)} {f2(-(cy + h / 2))} {f2(w)} {f2(h)}"

    @property
    def extent(self) -> float:
        return max(self.maxx - self.minx, self.maxy - self.miny, 1.0)


def yard_map(yard: Mapping[str, Any]) -> YardMap:
    frame = frame_for(float(yard["origin"]["lat"]), float(yard["origin"]["lon"]))
    yard_parts, nofly, dock = [], [], None
    xs: list[float] = []
    ys: list[float] = []
    for feature in (yard.get("outline") or {}).get("features", []):
        role = (feature.get("properties") or {}).get("role")
        geom = feature.get("geometry") or {}
        if role == "dock" and geom.get("type") == "Point":
            dx, dy = frame.to_local(geom["coordinates"][0], geom["coordinates"][1])
            dock = (float(dx), float(dy))
            continue
        d, gx, gy = geometry_d(frame, geom)
        if not d:
            continue
        if role == "yard":
            yard_parts.append(d)
            xs += gx
            ys += gy
        elif role == "no-fly":
            nofly.append(d)
    if dock is None and yard.get("dock"):
        dx, dy = frame.to_local(yard["dock"]["lon"], yard["dock"]["lat"])
        dock = (float(dx), float(dy))
    if dock is not None:
        xs.append(dock[0])
        ys.append(dock[1])
    if not xs:
        xs, ys = [-10.0, 10.0], [-10.0, 10.0]
    return YardMap(frame, "".join(yard_parts), nofly, dock, min(xs), min(ys), max(xs), max(ys))


def marker_radius(points: Sequence[tuple[float, float]], extent: float) -> float:
    """Markers as big as the products' spacing allows (40 % of the median nearest-neighbour
    distance), kept between 1/700 and 1/90 of the yard's extent so they stay visible."""
    lo, hi = extent / 700.0, extent / 90.0
    if len(points) < 2:
        return hi
    pts = np.asarray(points, dtype=float)
    sample = pts[:: max(1, len(pts) // 120)]
    d2 = ((sample[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2)
    d2[d2 == 0] = np.inf
    nn = np.sqrt(d2.min(axis=1))
    nn = nn[np.isfinite(nn)]
    if not len(nn):
        return hi
    return float(min(hi, max(lo, 0.4 * float(np.median(nn)))))


def arrow_head(x1: float, y1: float, x2: float, y2: float, length: float) -> str:
    """An SVG path (coordinates as given, already y-flipped) of an arrowhead at (x2, y2) pointing away from (x1, y1)."""
    dx, dy = x2 - x1, y2 - y1
    d = math.hypot(dx, dy)
    if d == 0:
        return ""
    length = min(length, d * 0.6)
    ux, uy = dx / d, dy / d
    bx, by = x2 - ux * length, y2 - uy * length
    w = length * 0.45
    return (f"M{f2(x2)} {f2(y2)}L{f2(bx - uy * w)} {f2(by + ux * w)}L{f2(bx + uy * w)} {f2(by - ux * w)}Z")


def nice_length(target_m: float) -> float:
    """1, 2 or 5 × 10^k metres, at most `target_m`."""
    if target_m <= 0:
        return 1.0
    k = math.floor(math.log10(target_m))
    for m in (5, 2, 1):
        if m * 10 ** k <= target_m:
            return m * 10 ** k
    return 10 ** k


def length_label(m: float) -> str:
    if m >= 1000:
        return f"{m / 1000:g} km"
    if m >= 1:
        return f"{m:g} m"
    return f"{m * 100:g} cm"


# ---------------------------------------------------------------- the yard page's layers

class Marker(NamedTuple):
    """One product on the yard map (attributes, not dict keys: Jinja2 renders 1,000 of them fast)."""

    id: str
    k: str  # the status symbol
    b: int  # the trust bucket
    x: str
    y: str  # SVG y = −north
    v: bool  # needs verification


class Row(NamedTuple):
    """One product in the yard page's table."""

    id: str
    url: str
    s: str
    v: bool
    t: str  # trust with 2 decimals (filters, sorting)
    tt: str  # trust as shown
    b: int
    pos: str
    when: str


def markers(yard_id: str, products: Iterable[Mapping[str, Any]]) -> list[Marker]:
    return [Marker(p["id"], STATUS_SYMBOL.get(p["status"], "o"), trust_bucket(p["trust"]),
                   f2(p["x_m"]), f2(-p["y_m"]), bool(p["verify"]))
            for p in products if p["x_m"] is not None and p["y_m"] is not None]


def when_s(t_s: float | None) -> str:
    """Seconds since the epoch → '2025-12-07 09:33' (UTC)."""
    if t_s is None:
        return "—"
    return dt.datetime.fromtimestamp(t_s, dt.UTC).strftime("%Y-%m-%d %H:%M")


def rows(yard_id: str, products: Iterable[Mapping[str, Any]]) -> list[Row]:
    prefix = f"/yards/{q(yard_id)}/products/"
    out = []
    for p in products:
        placed = p["x_m"] is not None and p["y_m"] is not None
        out.append(Row(p["id"], prefix + q(p["id"]), p["status"], bool(p["verify"]), f"{p['trust']:.2f}",
                       f"{p['trust']:.1f}", trust_bucket(p["trust"]),
                       f"{p['x_m']:.1f}, {p['y_m']:.1f}" if placed else "—", when_s(p["last_seen_at"])))
    return out


def relation_paths(products: Iterable[Mapping[str, Any]], relations: Iterable[tuple[str, str, float]]) -> list[dict[str, Any]]:
    """The trust graph as one <path> per trust bucket: each related pair once, at the lower
    trust of its two directions."""
    pos = {p["id"]: f"{f2(p['x_m'])} {f2(-p['y_m'])}" for p in products
           if p["x_m"] is not None and p["y_m"] is not None}
    pairs: dict[tuple[str, str], float] = {}
    for a, b, t in relations:
        if a == b or a not in pos or b not in pos:
            continue
        key = (a, b) if a < b else (b, a)
        t = float(t)
        pairs[key] = min(pairs.get(key, t), t)
    buckets: list[list[str]] = [[] for _ in TRUST_BUCKETS]
    for (a, b), t in pairs.items():
        buckets[trust_bucket(t)].append(f"M{pos[a]}L{pos[b]}")
    return [{"b": i, "d": "".join(segs), "n": len(segs)} for i, segs in enumerate(buckets) if segs]


def map_products(conn: Any, yard_id: str) -> list[dict[str, Any]]:
    """The few columns the yard map and table show, for every product of the yard (a lean
    read: `read.all_products` builds far more per product than a 1,000-row page needs)."""
    c = tables.products.c
    return [{"id": r.product_id, "status": r.status, "verify": bool(r.verify), "trust": float(r.trust),
             "x_m": r.x_m, "y_m": r.y_m, "last_seen_at": r.last_seen_at}
            for r in conn.execute(sa.select(c.product_id, c.status, c.verify, c.trust, c.x_m, c.y_m, c.last_seen_at)
                                  .where(c.yard_id == yard_id).order_by(c.product_id))]


def map_relations(conn: Any, yard_id: str) -> list[tuple[str, str, float]]:
    c = tables.relations.c
    return [(r.from_id, r.to_id, r.trust)
            for r in conn.execute(sa.select(c.from_id, c.to_id, c.trust).where(c.yard_id == yard_id))]


def yard_layers(conn: Any, yard_id: str) -> dict[str, Any]:
    """Everything the live update swaps: markers, relations, rows, counts, and the event id they reflect."""
    last_event = read.last_event_id(conn, yard_id)  # first: a later upload then triggers one more refresh
    yard = read.get_yard(conn, yard_id)
    products = map_products(conn, yard_id)
    relations = map_relations(conn, yard_id)
    return {"yard": yard, "products": products, "markers": markers(yard_id, products),
            "rows": rows(yard_id, products), "relations": relation_paths(products, relations),
            "n_relations": len(relations), "last_event": last_event, "counts": yard["counts"],
            "product_base": f"/yards/{q(yard_id)}/products/"}


# ---------------------------------------------------------------- pages

@router.get("/", response_class=HTMLResponse)
def yards_page(request: Request, who: User, db: DB, cursor: str | None = None) -> HTMLResponse:
    with db.read() as conn:
        page = read.list_yards(conn, read.MAX_LIMIT, cursor)
    return render("yards.html", who=who, yards=page.items, next_cursor=page.next_cursor)


@router.get("/yards/{yard_id}", response_class=HTMLResponse)
def yard_page(yard_id: str, request: Request, who: User, db: DB, msg: str | None = None) -> HTMLResponse:
    with db.read() as conn:
        layers = yard_layers(conn, yard_id)
        flights = read.list_flights(conn, yard_id, limit=8).items
    yard = layers["yard"]
    ymap = yard_map(yard)
    pts = [(p["x_m"], p["y_m"]) for p in layers["products"] if p["x_m"] is not None and p["y_m"] is not None]
    if pts:
        ymap.extend([x for x, _ in pts], [y for _, y in pts])
    r = marker_radius(pts, ymap.extent)
    return render("yard.html", who=who, flash=flash(msg), ymap=ymap, r=r, flights=flights,
                  events_url=f"/api/v1/yards/{q(yard_id)}/events", fragment_url=f"{yard_url(yard_id)}/fragment",
                  queue_url=f"{yard_url(yard_id)}/verify", **layers)


@router.get("/yards/{yard_id}/fragment", response_class=HTMLResponse)
def yard_fragment(yard_id: str, who: User, db: DB) -> HTMLResponse:
    with db.read() as conn:
        layers = yard_layers(conn, yard_id)
    return render("yard_fragment.html", who=who, queue_url=f"{yard_url(yard_id)}/verify", **layers)


@router.get("/yards/{yard_id}/flights/{flight_id}", response_class=HTMLResponse)
def flight_page(yard_id: str, flight_id: int, who: User, db: DB) -> HTMLResponse:
    with db.read() as conn:
        yard = read.get_yard(conn, yard_id)
        flight = read.get_flight(conn, yard_id, flight_id)
        changes: list[dict[str, Any]] = []
        cursor = None
        for _ in range(50):  # at most 50,000 changes on one page
            page = read.flight_changes(conn, yard_id, flight_id, limit=read.MAX_LIMIT, cursor=cursor)
            changes += page.items
            cursor = page.next_cursor
            if cursor is None:
                break
        sightings = read.flight_sightings(conn, flight_id)
    ymap = yard_map(yard)
    seen_d, sx, sy = geometry_d(ymap.frame, flight.get("seen_area"))
    pts = [(s["x_m"], s["y_m"]) for s in sightings if s["x_m"] is not None and s["y_m"] is not None]
    ymap.extend([x for x, _ in pts] + sx, [y for _, y in pts] + sy)
    r = marker_radius(pts, ymap.extent)
    dots = "".join(f"M{f2(x)} {f2(-y)}h0" for x, y in pts)
    moved, appeared, missing, rel_changed = [], [], [], []
    for c in changes:
        if c["kind"] == "moved" and c.get("from") and c.get("to") and c["from"].get("x_m") is not None \
                and c["to"].get("x_m") is not None:
            x1, y1, x2, y2 = c["from"]["x_m"], -c["from"]["y_m"], c["to"]["x_m"], -c["to"]["y_m"]
            moved.append({**c, "x1": f2(x1), "y1": f2(y1), "x2": f2(x2), "y2": f2(y2),
                          "head": arrow_head(x1, y1, x2, y2, 2.2 * r)})
        elif c["kind"] == "appeared" and c.get("to") and c["to"].get("x_m") is not None:
            appeared.append({**c, "x": f2(c["to"]["x_m"]), "y": f2(-c["to"]["y_m"])})
        elif c["kind"] == "missing" and c.get("from") and c["from"].get("x_m") is not None:
            missing.append({**c, "x": f2(c["from"]["x_m"]), "y": f2(-c["from"]["y_m"])})
        elif c["kind"] == "relation_changed":
            rel_changed.append(c)
    unplaced = [c for c in changes if c["kind"] in ("moved", "appeared", "missing")
                and c not in moved and c not in appeared and c not in missing]
    return render("flight.html", who=who, yard=yard, flight=flight, ymap=ymap, r=r, seen_d=seen_d, dots=dots,
                  moved=moved, appeared=appeared, missing=missing, rel_changed=rel_changed, unplaced=unplaced,
                  n_changes=len(changes))


@router.get("/yards/{yard_id}/verify", response_class=HTMLResponse)
def queue_page(yard_id: str, who: User, db: DB, x_m: str | None = None, y_m: str | None = None,
               cursor: str | None = None, msg: str | None = None) -> HTMLResponse:
    with db.read() as conn:
        yard = read.get_yard(conn, yard_id)
        ymap = yard_map(yard)
        px, py = parse_float(x_m), parse_float(y_m)
        picked = px is not None and py is not None
        if not picked:
            px, py = ymap.dock if ymap.dock is not None else (0.0, 0.0)
        page = read.verification_queue(conn, yard_id, near_xy=(px, py), limit=QUEUE_PAGE, cursor=cursor)
        everything = read.verification_queue(conn, yard_id, near_xy=(px, py), limit=read.MAX_LIMIT)
    items = [{**it, "etag": read.etag(yard_id, it["id"], it["version"]), "url": product_url(yard_id, it["id"])} for it in page.items]
    all_pts = [(it["x_m"], it["y_m"]) for it in everything.items if it["x_m"] is not None]
    ymap.extend([x for x, _ in all_pts] + [px], [y for _, y in all_pts] + [py])
    r = marker_radius(all_pts, ymap.extent)
    map_items = [{"id": it["id"], "x": f2(it["x_m"]), "y": f2(-it["y_m"]), "k": STATUS_SYMBOL.get(it["status"], "o"),
                  "b": trust_bucket(it["trust"]), "url": product_url(yard_id, it["id"])}
                 for it in everything.items if it["x_m"] is not None]
    more_url = None
    if page.next_cursor:
        more_url = f"{yard_url(yard_id)}/verify?" + urlencode(
            {"x_m": repr(px), "y_m": repr(py), "cursor": page.next_cursor} if picked else {"cursor": page.next_cursor},
            quote_via=quote)
    return render("queue.html", who=who, flash=flash(msg), yard=yard, ymap=ymap, r=r, items=items,
                  map_items=map_items, px=px, py=py, picked=picked, bx=repr(px) if picked else "",
                  by=repr(py) if picked else "", more_url=more_url, total=len(everything.items))


@router.get("/yards/{yard_id}/products/{product_id:path}", response_class=HTMLResponse)
def product_page(yard_id: str, product_id: str, who: User, db: DB, msg: str | None = None) -> HTMLResponse:
    with db.read() as conn:
        yard = read.get_yard(conn, yard_id)
        product = read.get_product(conn, yard_id, product_id)
        neighbours = []
        if product["x_m"] is not None:
            x0, y0 = product["x_m"], product["y_m"]
            near = NEIGHBOURHOOD_M
            neighbours = [p for p in read.all_products(conn, yard_id)
                          if p["x_m"] is not None and abs(p["x_m"] - x0) <= 3 * near and abs(p["y_m"] - y0) <= 3 * near]
    ymap = yard_map(yard)
    ctx = product_context(yard_id, product, neighbours, ymap)
    return render("product.html", who=who, flash=flash(msg), yard=yard, p=product, ymap=ymap, **ctx)


def flight_labels(points: Sequence[tuple[float, float, int]], tol: float) -> list[str]:
    """A label per (x, y, flight) point: "#a, #b" on the last of the points that lie within `tol`
    of each other (a product that stayed put), "" on the rest, so labels never sit on each other."""
    groups: list[list[int]] = []
    for i, (x, y, _) in enumerate(points):
        for g in groups:
            gx, gy, _ = points[g[0]]
            if abs(x - gx) <= tol and abs(y - gy) <= tol:
                g.append(i)
                break
        else:
            groups.append([i])
    labels = [""] * len(points)
    for g in groups:
        labels[g[-1]] = ", ".join(f"#{points[i][2]}" for i in g)
    return labels


def product_context(yard_id: str, p: Mapping[str, Any], neighbours: list[Mapping[str, Any]],
                    ymap: YardMap) -> dict[str, Any]:
    """The product page's maps: its neighbourhood (to correct the position) and its history plot."""
    out: dict[str, Any] = {}
    hist = [h for h in p["history"] if h["x_m"] is not None and h["y_m"] is not None]
    # The neighbourhood map: centred on the product (or its last sighting), at least ±NEIGHBOURHOOD_M.
    if p["x_m"] is not None:
        cx, cy = p["x_m"], p["y_m"]
    elif hist:
        cx, cy = hist[-1]["x_m"], hist[-1]["y_m"]
    else:
        cx, cy = (ymap.minx + ymap.maxx) / 2, (ymap.miny + ymap.maxy) / 2
    xs = [cx] + [h["x_m"] for h in hist]
    ys = [cy] + [h["y_m"] for h in hist]
    half = max(NEIGHBOURHOOD_M, (max(xs) - min(xs)) / 2 + 2, (max(ys) - min(ys)) / 2 + 2)
    mx, my = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2
    out["nb_vb"] = f"{f2(mx - half)} {f2(-(my + half))} {f2(2 * half)} {f2(2 * half)}"
    pts = [(n["x_m"], n["y_m"]) for n in neighbours]
    r = marker_radius(pts, 1e9) if len(pts) > 1 else half / 30  # 40 % of the spacing...
    r = min(max(r, half / 60), half / 14)  # ...but visible on a map 2·half wide
    out["nb_r"] = r
    out["nb"] = [{"id": n["id"], "x": f2(n["x_m"]), "y": f2(-n["y_m"]), "k": STATUS_SYMBOL.get(n["status"], "o"),
                  "b": trust_bucket(n["trust"]), "self": n["id"] == p["id"]}
                 for n in neighbours if abs(n["x_m"] - mx) <= half * 1.05 and abs(n["y_m"] - my) <= half * 1.05]
    out["nb_self"] = ({"x": f2(p["x_m"]), "y": f2(-p["y_m"]), "k": STATUS_SYMBOL.get(p["status"], "o"),
                       "b": trust_bucket(p["trust"])} if p["x_m"] is not None else None)
    bar = nice_length(half * 2 / 4)
    out["nb_bar"] = {"len": f2(bar), "label": length_label(bar), "x": f2(mx - half + half * 0.08),
                     "y": f2(-(my - half) - half * 0.08)}
    out["nb_font"] = f2(half / 11)
    out["nb_track"] = " ".join(f"{f2(h['x_m'])},{f2(-h['y_m'])}" for h in hist)
    old_hist = hist[:-1] if len(hist) > 1 else []
    old_labels = flight_labels([(h["x_m"], h["y_m"], h["flight_id"]) for h in old_hist], r)
    out["nb_hist"] = [{"x": f2(h["x_m"]), "y": f2(-h["y_m"]), "flight": h["flight_id"], "label": label}
                      for h, label in zip(old_hist, old_labels)]
    # The history plot: the product's positions over the flights, in time order.
    if hist:
        hx, hy = [h["x_m"] for h in hist], [h["y_m"] for h in hist]
        if p["x_m"] is not None:
            hx.append(p["x_m"])
            hy.append(p["y_m"])
        span = max(max(hx) - min(hx), max(hy) - min(hy), 1.0)
        pad = span * 0.3 + 0.3
        w = max(max(hx) - min(hx), span) + 2 * pad
        h = max(max(hy) - min(hy), span * 0.6) + 2 * pad
        hcx, hcy = (max(hx) + min(hx)) / 2, (max(hy) + min(hy)) / 2
        out["h_vb"] = f"{f2(hcx - w / 2)} {f2(-(hcy + h / 2))} {f2(w)} {f2(h)}"
        u = max(w, h) / 100  # one "unit" of the plot: 1 % of its size
        out["h_u"] = u
        labels = flight_labels([(hh["x_m"], hh["y_m"], hh["flight_id"]) for hh in hist], 3 * u)
        out["h_pts"] = [{"x": f2(hh["x_m"]), "y": f2(-hh["y_m"]), "s": f2(max(hh["sigma_m"] or 0, 0)),
                         "flight": hh["flight_id"], "label": label, "b": trust_bucket(hh["trust"]),
                         "lx": f2(hh["x_m"] + 2.5 * u), "ly": f2(-hh["y_m"] - 2.5 * u)}
                        for hh, label in zip(hist, labels)]
        out["h_line"] = " ".join(f"{f2(hh['x_m'])},{f2(-hh['y_m'])}" for hh in hist)
        out["h_head"] = (arrow_head(hist[-2]["x_m"], -hist[-2]["y_m"], hist[-1]["x_m"], -hist[-1]["y_m"], 4 * u)
                         if len(hist) > 1 else "")
        bar = nice_length(w / 4)
        out["h_bar"] = {"len": f2(bar), "label": length_label(bar), "x": f2(hcx - w / 2 + 3 * u),
                        "y": f2(-(hcy - h / 2) - 3 * u)}
        out["h_now"] = {"x": f2(p["x_m"]), "y": f2(-p["y_m"])} if p["x_m"] is not None else None
    else:
        out["h_vb"] = None
    out["etag"] = p["etag"]
    out["reasons"] = p["reasons"]
    out["relations"] = [{**rel, "out": rel["from"] == p["id"], "other": rel["to"] if rel["from"] == p["id"] else rel["from"],
                         "url": product_url(yard_id, rel["to"] if rel["from"] == p["id"] else rel["from"])}
                        for rel in p["relations"]]
    return out


@router.post("/yards/{yard_id}/products/{product_id:path}/verify")
def verify_post(yard_id: str, product_id: str, who: FormUser, db: DB,
                action: Annotated[str, Form()] = "", etag: Annotated[str, Form()] = "",
                note: Annotated[str, Form()] = "", lat: Annotated[str, Form()] = "",
                lon: Annotated[str, Form()] = "", back: Annotated[str, Form()] = "",
                bx: Annotated[str, Form()] = "", by: Annotated[str, Form()] = "") -> RedirectResponse:
    """Record a verification with the ETag the form was rendered with, then 303 back."""
    note = note.replace("\r\n", "\n")
    flat, flon = parse_float(lat), parse_float(lon)
    if action not in ACTIONS:
        code = "bad_action"
    elif len(note) > MAX_NOTE_CHARS:
        code = "note_long"
    elif not etag or etag.strip() == "*":  # a page always sends the tag it was rendered with
        code = "stale"
    elif action == "correct" and (flat is None or flon is None or not -90 <= flat <= 90 or not -180 <= flon <= 180):
        code = "position"
    else:
        try:
            apply_verification(db, yard_id, product_id, action=action, note=note,
                               lat=flat if action == "correct" else None, lon=flon if action == "correct" else None,
                               by=who.name, if_match=etag, now_s=now_s())
            code = ACTION_DONE[action]
        except (PreconditionFailed, PreconditionRequired):
            code = "stale"
        except BadInput:
            code = "invalid"
    if back == "queue":
        params = {"msg": code}
        fx, fy = parse_float(bx), parse_float(by)
        if fx is not None and fy is not None:
            params = {"x_m": repr(fx), "y_m": repr(fy), **params}
        target = f"{yard_url(yard_id)}/verify?" + urlencode(params, quote_via=quote)
    else:
        target = f"{product_url(yard_id, product_id)}?msg={code}"
    return RedirectResponse(target, status_code=303)


# ---------------------------------------------------------------- signing in and out

@router.get("/login", response_class=HTMLResponse)
def login_page(request: Request, db: DB, next: str | None = None, msg: str | None = None) -> HTMLResponse:
    token = request.cookies.get(LOGIN_CSRF_COOKIE) or ""
    if len(token) < 32:
        token = secrets.token_urlsafe(32)
    who = None
    cookie = request.cookies.get(SESSION_COOKIE)
    if cookie:
        with db.read() as conn:
            who = session_principal(conn, cookie, now_s())
    out = render("login.html", who=who, flash=flash(msg), csrf=token, next=safe_next(next))
    out.set_cookie(LOGIN_CSRF_COOKIE, token, max_age=LOGIN_CSRF_MAX_AGE_S, path="/login", httponly=True,
                   samesite="strict", secure=secure_cookies(request))
    return out


@router.post("/login")
def login_post(request: Request, db: DB, csrf: Annotated[str, Form()] = "", token: Annotated[str, Form()] = "",
               name: Annotated[str, Form()] = "", password: Annotated[str, Form()] = "",
               next: Annotated[str, Form()] = "/") -> Response:
    # Double-submit: the hidden field must equal the pre-session cookie GET /login set.
    if not csrf_ok(request.cookies.get(LOGIN_CSRF_COOKIE), csrf):
        return error_page(request, 403, CSRF_REFUSED)
    target = safe_next(next)
    token, name = token.strip(), name.strip()
    if not token and not (name and password):
        return RedirectResponse(login_url(target, "login_empty"), status_code=303)
    try:
        with db.read() as conn:
            who = token_principal(conn, token) if token else password_principal(conn, name, password)
    except Unauthorized:
        return RedirectResponse(login_url(target, "login_failed"), status_code=303)
    if who.role != "operator":
        return RedirectResponse(login_url(target, "login_role"), status_code=303)
    with db.write() as conn:
        value, _ = open_session(conn, who, now_s())
    out = RedirectResponse(target, status_code=303)
    out.set_cookie(SESSION_COOKIE, value, max_age=int(SESSION_LIFETIME_S), path="/", httponly=True,
                   samesite="strict", secure=secure_cookies(request))
    out.delete_cookie(LOGIN_CSRF_COOKIE, path="/login", httponly=True, samesite="strict",
                      secure=secure_cookies(request))
    return out


@router.post("/logout")
def logout_post(request: Request, who: FormUser, db: DB) -> Response:
    cookie = request.cookies.get(SESSION_COOKIE)
    if cookie:
        with db.write() as conn:
            close_session(conn, cookie)
    out = RedirectResponse(login_url(None, "signed_out"), status_code=303)
    out.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="strict", secure=secure_cookies(request))
    return out
