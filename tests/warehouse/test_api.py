"""The JSON API end to end (in-process HTTP), on SQLite and on PostgreSQL."""

from __future__ import annotations

import csv
import io
import json
import urllib.parse

import pytest

from tests.warehouse.twins import Flight, grid_positions, make_twin

T0 = 1_765_000_000.0
DAY = 86400.0


def upload(client, wh, twin, role="drone", yard=None):
    return client.post(f"/api/v1/yards/{yard or wh.yard_id}/twins", content=json.dumps(twin),
                       headers={**wh.auth(role), "Content-Type": "application/json"})


def products(client, wh, **params):
    r = client.get(f"/api/v1/yards/{wh.yard_id}/products", params={"limit": 1000, **params}, headers=wh.auth())
    assert r.status_code == 200, r.text
    return {p["id"]: p for p in r.json()["items"]}


def product_url(wh, pid: str) -> str:
    return f"/api/v1/yards/{wh.yard_id}/products/{urllib.parse.quote(pid, safe='')}"


# ---------------------------------------------------------------- uploads and their statuses

def test_upload_stores_once_and_answers_the_same_flight_id(client, wh) -> None:
    twin = make_twin(Flight(grid_positions(30)))
    first = upload(client, wh, twin)
    assert first.status_code == 201
    again = upload(client, wh, twin)
    assert again.status_code == 200 and again.json() == first.json()
    flights = client.get(f"/api/v1/yards/{wh.yard_id}/flights", headers=wh.auth()).json()["items"]
    assert [f["id"] for f in flights] == [first.json()["flight_id"]]
    assert flights[0]["drone"] == "drone-1" and flights[0]["products"] == 30


def test_upload_key_order_does_not_make_another_twin(client, wh) -> None:
    twin = make_twin(Flight(grid_positions(5)))
    a = upload(client, wh, twin).json()
    reordered = dict(reversed(list(twin.items())))
    b = upload(client, wh, reordered)
    assert b.status_code == 200 and b.json() == a


@pytest.mark.parametrize(("headers", "body", "status", "needle"), [
    ({}, "twin", 401, "Bearer"),
    ({"Authorization": "Bearer ysw_not-a-token"}, "twin", 401, "not valid"),
    ("operator", "twin", 403, "drone"),
    ("drone", "text", 415, "application/json"),
    ("drone", "{not json", 400, "not JSON"),
    ("drone", "bad-trust", 422, "products/0/trust"),
    ("drone", "no-products", 422, "products"),
])
def test_upload_errors_have_clear_statuses(client, wh, headers, body, status, needle) -> None:
    twin = make_twin(Flight(grid_positions(3)))
    if headers in ("drone", "operator"):
        headers = wh.auth(headers)
    ctype = "application/json"
    if body == "twin":
        content = json.dumps(twin)
    elif body == "text":
        content, ctype = json.dumps(twin), "text/plain"
    elif body == "bad-trust":
        twin["products"][0]["trust"] = 7.5
        content = json.dumps(twin)
    elif body == "no-products":
        del twin["products"]
        content = json.dumps(twin)
    else:
        content = body
    r = client.post(f"/api/v1/yards/{wh.yard_id}/twins", content=content, headers={**headers, "Content-Type": ctype})
    assert r.status_code == status, r.text
    assert needle in r.text
    if body == "bad-trust":
        assert r.json()["path"] == "/products/0/trust"  # a JSON Pointer to the first error
    if body == "no-products":
        assert r.json()["path"] == ""  # the root lacks it
    assert client.get(f"/api/v1/yards/{wh.yard_id}/flights", headers=wh.auth()).json()["items"] == []


def test_upload_to_an_unknown_yard_is_404(client, wh) -> None:
    r = upload(client, wh, make_twin(Flight(grid_positions(3))), yard="nowhere")
    assert r.status_code == 404 and r.json()["detail"] == "unknown yard"


def test_upload_above_the_body_limit_is_413(client, wh) -> None:
    big = b'{"schema": "yardscan.twin/1", "pad": "' + b"x" * (9 * 2**20) + b'"}'
    r = client.post(f"/api/v1/yards/{wh.yard_id}/twins", content=big,
                    headers={**wh.auth("drone"), "Content-Type": "application/json"})
    assert r.status_code == 413 and "MiB" in r.json()["detail"]


def test_reads_need_an_operator_token(client, wh) -> None:
    assert client.get("/api/v1/yards").status_code == 401
    assert client.get("/api/v1/yards", headers=wh.auth("drone")).status_code == 403
    r = client.get("/api/v1/yards", headers=wh.auth())
    assert r.status_code == 200 and [y["id"] for y in r.json()["items"]] == ["y1"]


def test_openapi_document_is_served_locally(client) -> None:
    r = client.get("/api/v1/openapi.json")
    assert r.status_code == 200
    doc = r.json()
    assert "/api/v1/yards/{yard_id}/twins" in doc["paths"]
    assert "cdn" not in r.text.lower()
    assert client.get("/docs").status_code == 404  # Swagger UI would load its code from a CDN


# ---------------------------------------------------------------- the yard's state

def test_products_are_paged_with_a_cursor_and_filtered(client, wh) -> None:
    trust = {f"P{i:05d}": (1.5 if i % 10 == 0 else 4.2) for i in range(120)}
    assert upload(client, wh, make_twin(Flight(grid_positions(120), trust=trust))).status_code == 201
    seen, cursor, pages = [], None, 0
    while True:
        params = {"limit": 50, **({"cursor": cursor} if cursor else {})}
        page = client.get(f"/api/v1/yards/{wh.yard_id}/products", params=params, headers=wh.auth()).json()
        seen += [p["id"] for p in page["items"]]
        pages += 1
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert pages == 3 and seen == sorted(trust) and len(set(seen)) == 120
    low = products(client, wh, max_trust=2.0)
    assert set(low) == {k for k, v in trust.items() if v < 2} and all(p["status"] == "new" for p in low.values())
    assert set(products(client, wh, status="verify")) == set(low)
    assert set(products(client, wh, q="P0011")) == {f"P0011{i}" for i in range(10)}
    p = products(client, wh)["P00003"]
    assert p["lat"] is not None and p["x_m"] == pytest.approx(-55.0 + 3 * 1.2, abs=0.05)
    assert p["first_seen"]["flight_id"] == p["last_seen"]["flight_id"] and p["sigma_m"] > 0


@pytest.mark.parametrize("params", [{"limit": 0}, {"limit": 1001}, {"cursor": "%%%"}, {"status": "lost"},
                                    {"min_trust": 7}])
def test_bad_list_parameters_are_refused(client, wh, params) -> None:
    r = client.get(f"/api/v1/yards/{wh.yard_id}/products", params=params, headers=wh.auth())
    assert r.status_code in (400, 422) and r.json()["detail"]


def test_product_history_relations_and_etag(client, wh) -> None:
    pos = grid_positions(12)
    upload(client, wh, make_twin(Flight(pos, t_s=T0)))
    upload(client, wh, make_twin(Flight(pos, t_s=T0 + DAY)))
    r = client.get(product_url(wh, "P00005"), headers=wh.auth())
    assert r.status_code == 200
    body = r.json()
    assert [h["flight_id"] for h in body["history"]] == [1, 2]
    assert body["status"] == "ok" and body["agreeing_flights"] == 2 and body["flights_seen"] == 2
    assert body["relations"] and all({"from", "to", "direction", "trust"} <= set(x) for x in body["relations"])
    assert r.headers["etag"] == body["etag"]
    assert client.get(product_url(wh, "P00005"), headers={**wh.auth(), "If-None-Match": body["etag"]}).status_code == 304
    assert client.get(product_url(wh, "nope"), headers=wh.auth()).status_code == 404


def test_yard_answers_outline_counts_and_last_flight(client, wh) -> None:
    upload(client, wh, make_twin(Flight(grid_positions(7))))
    y = client.get(f"/api/v1/yards/{wh.yard_id}", headers=wh.auth()).json()
    roles = [f["properties"]["role"] for f in y["outline"]["features"]]
    assert roles == ["yard", "no-fly", "dock"]
    assert y["counts"]["new"] == 7 and y["counts"]["total"] == 7 and y["last_flight"]["id"] == 1


# ---------------------------------------------------------------- changes between flights

def test_changes_report_moved_appeared_missing_and_turned_relations(client, wh) -> None:
    pos = grid_positions(40)
    upload(client, wh, make_twin(Flight(pos, t_s=T0, relations_k=40)))  # every pair related
    later = dict(pos)
    later["P00007"] = (pos["P00007"][0] + 3.0, pos["P00007"][1] + 4.0)  # 5 m north-east-ish
    del later["P00011"]
    later["NEW-1"] = (10.0, 10.0)
    f2 = upload(client, wh, make_twin(Flight(later, t_s=T0 + DAY, relations_k=40))).json()["flight_id"]
    items = client.get(f"/api/v1/yards/{wh.yard_id}/flights/{f2}/changes", params={"limit": 1000},
                       headers=wh.auth()).json()["items"]
    by_kind: dict[str, list] = {}
    for c in items:
        by_kind.setdefault(c["kind"], []).append(c)
    (moved,) = by_kind["moved"]
    assert moved["product_id"] == "P00007" and moved["distance_m"] == pytest.approx(5.0, abs=0.05)
    assert moved["direction"] == "NE" and moved["bearing_deg"] == pytest.approx(36.87, abs=0.5)
    assert [c["product_id"] for c in by_kind["appeared"]] == ["NEW-1"]
    assert [c["product_id"] for c in by_kind["missing"]] == ["P00011"]
    assert by_kind["relation_changed"] and all("P00007" in (c["product_id"], c["to"]) for c in by_kind["relation_changed"])
    flight = client.get(f"/api/v1/yards/{wh.yard_id}/flights/{f2}", headers=wh.auth()).json()
    assert flight["changes"] == {"moved": 1, "appeared": 1, "missing": 1,
                                 "relations_changed": len(by_kind["relation_changed"])}
    assert flight["seen_area"]["type"] == "Polygon" and flight["seen_area_m2"] == pytest.approx(9600, rel=0.01)
    state = products(client, wh)
    assert state["P00007"]["status"] == "moved" and state["P00011"]["status"] == "missing"
    assert state["NEW-1"]["status"] == "new" and state["P00000"]["status"] == "ok"


def test_missing_only_inside_the_area_the_camera_saw(client, wh) -> None:
    pos = grid_positions(40)
    upload(client, wh, make_twin(Flight(pos, t_s=T0)))
    # The second flight saw only the western strip x < -50 and none of the products.
    f2 = upload(client, wh, make_twin(Flight({"Z": (-58.0, -39.0)}, t_s=T0 + DAY,
                                             seen_area_m=(-60.0, -40.0, -50.0, 40.0))))
    missing = {c["product_id"] for c in client.get(
        f"/api/v1/yards/{wh.yard_id}/flights/{f2.json()['flight_id']}/changes", params={"kind": "missing"},
        headers=wh.auth()).json()["items"]}
    expected = {pid for pid, (x, y) in pos.items() if -59.5 < x < -50.5 and -39.5 < y < 39.5}
    assert missing == expected and 0 < len(expected) < 40
    # Without a seen area, a flight concludes nothing about absence.
    f3 = upload(client, wh, make_twin(Flight({"Z": (-58.0, -39.0)}, t_s=T0 + 2 * DAY, seen_area_m=None)))
    assert client.get(f"/api/v1/yards/{wh.yard_id}/flights/{f3.json()['flight_id']}/changes",
                      params={"kind": "missing"}, headers=wh.auth()).json()["items"] == []


def test_two_drones_over_two_halves_in_one_hour_combine(client, wh) -> None:
    pos = grid_positions(60, x0=-55.0, cols=10, spacing_m=10.0)  # x from -55 to 35
    west = {k: v for k, v in pos.items() if v[0] < 0}
    east = {k: v for k, v in pos.items() if v[0] >= 0}
    upload(client, wh, make_twin(Flight(west, t_s=T0, seen_area_m=(-60, -40, 0, 40))))
    other = make_twin(Flight(east, t_s=T0 + 600, seen_area_m=(0, -40, 60, 40)))
    assert upload(client, wh, other).status_code == 201
    state = products(client, wh)
    assert set(state) == set(pos) and all(p["status"] == "new" for p in state.values())
    # An hour later both halves again, one flight each, in the opposite order: nothing missing, all agree.
    upload(client, wh, make_twin(Flight(east, t_s=T0 + 3600, seen_area_m=(0, -40, 60, 40))))
    upload(client, wh, make_twin(Flight(west, t_s=T0 + 4000, seen_area_m=(-60, -40, 0, 40))))
    state = products(client, wh)
    assert all(p["status"] == "ok" and p["agreeing_flights"] == 2 for p in state.values())
    assert products(client, wh, status="verify") == {}


def test_same_id_at_two_places_within_the_hour_is_queued(client, wh) -> None:
    upload(client, wh, make_twin(Flight({"A": (-30.0, 0.0), "B": (5.0, 5.0)}, t_s=T0)))
    upload(client, wh, make_twin(Flight({"A": (20.0, 0.0)}, t_s=T0 + 900, seen_area_m=(10, -10, 30, 10))))
    queue = client.get(f"/api/v1/yards/{wh.yard_id}/verifications", headers=wh.auth()).json()["items"]
    assert [q["id"] for q in queue] == ["A"]
    assert [r["reason"] for r in queue[0]["reasons"]] == ["two_places"]


def test_a_late_upload_does_not_take_the_state_back(client, wh) -> None:
    old = make_twin(Flight({"A": (0.0, 0.0)}, t_s=T0))
    new = make_twin(Flight({"A": (10.0, 0.0)}, t_s=T0 + DAY))
    upload(client, wh, new)
    upload(client, wh, old)
    a = products(client, wh)["A"]
    assert a["x_m"] == pytest.approx(10.0, abs=0.05) and a["last_seen"]["flight_id"] == 1
    hist = client.get(product_url(wh, "A"), headers=wh.auth()).json()["history"]
    assert [h["flight_id"] for h in hist] == [2, 1]  # ordered by when they were seen


def test_queue_reasons_and_nearest_first_order(client, wh) -> None:
    pos = {"LOW": (-40.0, 0.0), "FAR": (40.0, 0.0), "MID": (0.0, 0.0), "OK": (10.0, 10.0)}
    upload(client, wh, make_twin(Flight(pos, t_s=T0, trust={"LOW": 1.0, "FAR": 1.0, "MID": 1.0})))
    q = client.get(f"/api/v1/yards/{wh.yard_id}/verifications", params={"x_m": 38, "y_m": 0},
                   headers=wh.auth()).json()["items"]
    assert [i["id"] for i in q] == ["FAR", "MID", "LOW"]
    assert all(i["reasons"][0]["reason"] == "low_trust" for i in q)
    assert q[0]["distance_m"] == pytest.approx(2.0, abs=0.1)


# ---------------------------------------------------------------- verifications

def verify(client, wh, pid, action, etag, **extra):
    return client.post(product_url(wh, pid) + "/verification", json={"action": action, **extra},
                       headers={**wh.auth(), **({"If-Match": etag} if etag else {})})


def test_verification_needs_the_current_etag(client, wh) -> None:
    upload(client, wh, make_twin(Flight({"A": (0.0, 0.0), "B": (3.0, 0.0)}, t_s=T0, trust={"A": 1.0})))
    etag = client.get(product_url(wh, "A"), headers=wh.auth()).headers["etag"]
    assert verify(client, wh, "A", "confirm", None).status_code == 428
    r = verify(client, wh, "A", "confirm", etag, note="checked by eye")
    assert r.status_code == 200 and r.json()["status"] == "verified" and r.json()["verify"] is False
    stale = verify(client, wh, "A", "missing", etag)
    assert stale.status_code == 412 and "changed" in stale.json()["detail"]
    assert products(client, wh)["A"]["status"] == "verified"
    assert verify(client, wh, "B", "confirm", etag, note="x").status_code == 412
    drone = client.post(product_url(wh, "A") + "/verification", json={"action": "confirm"},
                        headers={**wh.auth("drone"), "If-Match": r.headers["etag"]})
    assert drone.status_code == 403
    assert verify(client, wh, "A", "explode", r.headers["etag"]).status_code == 422


def test_correct_missing_reject_and_the_history(client, wh) -> None:
    upload(client, wh, make_twin(Flight({"A": (0.0, 0.0), "B": (5.0, 0.0), "C": (9.0, 0.0)}, t_s=T0)))
    lon, lat = wh.frame.to_wgs84(2.0, 1.0)
    tag = lambda pid: client.get(product_url(wh, pid), headers=wh.auth()).headers["etag"]  # noqa: E731
    r = verify(client, wh, "A", "correct", tag("A"), lat=float(lat), lon=float(lon), note="measured")
    assert r.status_code == 200
    assert r.json()["x_m"] == pytest.approx(2.0, abs=0.01) and r.json()["sigma_m"] == pytest.approx(0.1)
    assert verify(client, wh, "A", "correct", r.headers["etag"]).status_code == 400  # no position
    assert verify(client, wh, "B", "missing", tag("B")).json()["status"] == "missing"
    assert verify(client, wh, "C", "reject", tag("C"), note="not our tag").json()["status"] == "rejected"
    a = client.get(product_url(wh, "A"), headers=wh.auth()).json()
    assert [(v["action"], v["note"], v["by"], v["holds"]) for v in a["verifications"]] == [
        ("correct", "measured", "op-1", True)]
    events = client.get(f"/api/v1/yards/{wh.yard_id}/events", headers=wh.auth()).json()["items"]
    assert [e["data"]["action"] for e in events if e["kind"] == "verification"] == ["correct", "missing", "reject"]


def test_a_verification_holds_until_a_flight_contradicts_it(client, wh) -> None:
    pos = {"A": (0.0, 0.0), "B": (4.0, 0.0)}
    upload(client, wh, make_twin(Flight(pos, t_s=T0)))
    etag = client.get(product_url(wh, "A"), headers=wh.auth()).headers["etag"]
    verify(client, wh, "A", "confirm", etag)
    upload(client, wh, make_twin(Flight(pos, t_s=T0 + DAY)))  # agrees
    assert products(client, wh)["A"]["status"] == "verified"
    upload(client, wh, make_twin(Flight({"A": (20.0, 0.0), "B": (4.0, 0.0)}, t_s=T0 + 2 * DAY)))  # moved
    a = client.get(product_url(wh, "A"), headers=wh.auth()).json()
    assert a["status"] == "moved" and a["verify"] and a["verifications"][0]["holds"] is False
    assert a["verifications"][0]["superseded_by_flight_id"] == 3


# ---------------------------------------------------------------- events and exports

def test_events_are_an_append_only_replayable_log(client, wh) -> None:
    upload(client, wh, make_twin(Flight(grid_positions(3), t_s=T0)))
    upload(client, wh, make_twin(Flight(grid_positions(4), t_s=T0 + DAY)))
    url = f"/api/v1/yards/{wh.yard_id}/events"
    everything = client.get(url, params={"limit": 1000}, headers=wh.auth()).json()["items"]
    kinds = [e["kind"] for e in everything]
    assert kinds.count("flight_stored") == 2 and kinds.count("product_appeared") == 4
    ids = [e["id"] for e in everything]
    assert ids == sorted(ids)
    replay, after = [], 0
    while True:
        page = client.get(url, params={"after": after, "limit": 2}, headers=wh.auth()).json()
        replay += page["items"]
        if page["next_cursor"] is None:
            break
        after = int(page["next_cursor"])
    assert replay == everything
    by_cursor = client.get(url, params={"cursor": str(ids[1]), "limit": 1000}, headers=wh.auth()).json()["items"]
    assert by_cursor == everything[2:]
    assert client.get(url, params={"after": ids[-1]}, headers=wh.auth()).json() == {"items": [], "next_cursor": None}


HOSTILE = ["<img src=x onerror=alert(1)>", "\"><script>alert('x')</script>", "'; DROP TABLE products; --",
           "a/b?c#d e", "100%_off\\", "=HYPERLINK(\"http://x\")", "ÄÖÜ-カタカナ-🙂"]


def test_hostile_ids_are_stored_and_returned_byte_for_byte(client, wh) -> None:
    pos = {pid: (i * 3.0 - 10.0, 5.0) for i, pid in enumerate(HOSTILE)}
    assert upload(client, wh, make_twin(Flight(pos))).status_code == 201
    assert set(products(client, wh)) == set(HOSTILE)
    for pid in HOSTILE:
        r = client.get(product_url(wh, pid), headers=wh.auth())
        assert r.status_code == 200 and r.json()["id"] == pid
    assert set(products(client, wh, q="100%_")) == {"100%_off\\"}  # LIKE wildcards are literal
    assert products(client, wh, q="%") == {"100%_off\\": products(client, wh)["100%_off\\"]}
    gj = client.get(f"/api/v1/yards/{wh.yard_id}/products.geojson", headers=wh.auth())
    assert gj.headers["content-type"].startswith("application/geo+json")
    assert {f["id"] for f in gj.json()["features"]} == set(HOSTILE)
    rows = list(csv.DictReader(io.StringIO(client.get(f"/api/v1/yards/{wh.yard_id}/products.csv",
                                                      headers=wh.auth()).text)))
    ids = {r["id"] for r in rows}
    assert "'=HYPERLINK(\"http://x\")" in ids and "=HYPERLINK(\"http://x\")" not in ids  # no formula
    assert ids - {"'=HYPERLINK(\"http://x\")"} == set(HOSTILE) - {"=HYPERLINK(\"http://x\")"}


def test_hostile_yard_names_and_ids_round_trip(client, wh, tmp_path) -> None:
    import time

    from tests.warehouse.twins import yard_geojson
    from warehouse.yards import add_yard

    name = "<img src=x onerror=alert(1)> \"yard\" '; DROP TABLE yards; --"
    with wh.db.write() as conn:
        add_yard(conn, "y-'\"<b>", yard_geojson(tmp_path / "h.geojson", name=name), time.time())
    yards = client.get("/api/v1/yards", headers=wh.auth()).json()["items"]
    assert {(y["id"], y["name"]) for y in yards} >= {("y-'\"<b>", name)}
    r = client.get("/api/v1/yards/" + urllib.parse.quote("y-'\"<b>", safe=""), headers=wh.auth())
    assert r.status_code == 200 and r.json()["name"] == name
    assert r.json()["outline"]["features"][0]["properties"]["name"] == name
