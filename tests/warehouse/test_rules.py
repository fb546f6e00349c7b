"""The merge rules (warehouse.rules): table-driven cases and invariants on seeded random flights."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from warehouse import rules
from warehouse.rules import ProductState, Sighting

T0 = 1_765_000_000.0
DAY = 86400.0


def state(x=0.0, y=0.0, *, status="ok", trust=4.0, t=T0, flight=1, sigma=0.05, agreeing=1) -> ProductState:
    return ProductState("A", status, x, y, sigma, trust, t, flight, agreeing)


def seen(x=0.0, y=0.0, *, trust=4.0, t=T0 + DAY, flight=2, sigma=0.05, flag="ok", spread=None) -> Sighting:
    return Sighting("A", flight, t, x, y, sigma, trust, flag, spread)


@pytest.mark.parametrize(("before", "sighting", "status", "change", "reasons"), [
    (None, seen(), "new", "appeared", []),
    (None, seen(trust=1.0, flag="verify"), "new", "appeared", ["low_trust"]),
    (state(), seen(0.1, 0.0), "ok", None, []),
    (state(), seen(5.0, 0.0), "moved", "moved", ["moved"]),
    (state(), seen(5.0, 0.0, t=T0 + 600), "moved", "moved", ["two_places"]),  # 10 min later, 5 m away
    (state(status="missing"), seen(0.0, 0.0), "ok", "reappeared", []),
    (state(status="missing"), seen(9.0, 0.0), "moved", "reappeared", ["moved"]),
    (state(status="verified"), seen(0.05, 0.0), "verified", None, []),
    (state(status="verified"), seen(0.05, 0.0, trust=1.0, flag="verify"), "ok", None, ["low_trust"]),
    (state(status="verified"), seen(6.0, 0.0), "moved", "moved", ["moved"]),
    (state(status="rejected"), seen(6.0, 0.0), "rejected", None, []),
    (state(), seen(spread=3.5), "ok", None, ["two_places"]),
])
def test_merge_table(before, sighting, status, change, reasons) -> None:
    out = rules.merge(before, sighting)
    assert out.state.status == status and out.change == change
    assert [r for r, _ in out.state.reasons] == reasons


def test_the_same_sighting_in_a_later_twin_counts_once() -> None:
    first = rules.merge(None, seen(0.0, 0.0, t=T0, flight=1, trust=3.0)).state
    again = rules.merge(first, seen(0.02, 0.0, t=T0, flight=2, trust=3.5))
    assert again.change is None and again.state.agreeing_flights == 1
    assert again.state.x_m == 0.02 and again.state.trust == 3.5 and again.state.last_flight_id == 2
    assert again.state.status == "new"


def test_an_older_sighting_never_takes_the_state_back() -> None:
    p = state(t=T0 + DAY, flight=2)
    out = rules.merge(p, seen(30.0, 0.0, t=T0, flight=1))
    assert not out.applied and out.state.x_m == 0.0 and out.state.reasons == ()
    close = rules.merge(p, seen(30.0, 0.0, t=T0 + DAY - 60, flight=1))
    assert not close.applied and [r for r, _ in close.state.reasons] == ["two_places"]


@pytest.mark.parametrize(("sa", "sb", "threshold"), [
    (0.05, 0.05, rules.MOVE_MIN_M),  # precise positions: the floor
    (0.3, 0.4, 1.5),  # 3 · hypot(0.3, 0.4)
    (None, None, 3 * math.hypot(rules.DEFAULT_SIGMA_M, rules.DEFAULT_SIGMA_M)),
])
def test_moved_threshold_accounts_for_both_sigmas(sa, sb, threshold) -> None:
    assert rules.moved_threshold_m(sa, sb) == pytest.approx(threshold)


def test_trust_grows_with_agreeing_flights_and_decays_with_age() -> None:
    trusts, p = [], None
    for k in range(6):
        p = rules.merge(p, seen(0.01 * k, 0.0, trust=3.0, t=T0 + k * DAY, flight=k + 1)).state
        trusts.append(p.trust)
    assert trusts[0] == 3.0 and all(b > a for a, b in zip(trusts, trusts[1:])) and trusts[-1] < 5.0
    fresh = rules.agreeing_trust(4.5, 0.0, 3.0)
    stale = rules.agreeing_trust(4.5, 60 * DAY, 3.0)
    assert fresh > stale >= rules.agreeing_trust(0.0, 0.0, 3.0)
    assert rules.decayed_trust(4.0, rules.TRUST_HALF_LIFE_S) == pytest.approx(2.0)


@pytest.mark.parametrize(("dx", "dy", "bearing", "name"), [
    (0.0, 4.0, 0.0, "N"), (-1e-4, 4.0, 0.0, "N"), (3.0, 3.0, 45.0, "NE"), (4.0, 0.0, 90.0, "E"),
    (0.0, -4.0, 180.0, "S"), (-4.0, 0.0, 270.0, "W"), (-3.0, 3.0, 315.0, "NW"),
])
def test_bearing_and_compass(dx, dy, bearing, name) -> None:
    b = rules.bearing_deg(0.0, 0.0, dx, dy)
    assert b == pytest.approx(bearing) and 0.0 <= b < 360.0 and rules.compass(b) == name


def test_agreeing_positions_fuse_and_sigma_shrinks() -> None:
    out = rules.merge(state(0.0, 0.0, sigma=0.1), seen(0.2, 0.0, sigma=0.1)).state
    assert out.x_m == pytest.approx(0.1) and out.sigma_m == pytest.approx(0.1 / math.sqrt(2), abs=1e-4)


@pytest.mark.parametrize(("action", "status"), [("confirm", "verified"), ("missing", "missing"),
                                                 ("reject", "rejected")])
def test_verifications_clear_the_queue(action, status) -> None:
    p = ProductState("A", "moved", 1.0, 1.0, 0.1, 2.0, T0, 1, 1, (("moved", "x"),))
    out = rules.verified_state(p, action)
    assert out.status == status and out.reasons == ()


def test_a_correction_sets_a_precise_position() -> None:
    out = rules.verified_state(state(), "correct", 3.0, 4.0)
    assert (out.x_m, out.y_m, out.sigma_m, out.status) == (3.0, 4.0, rules.VERIFIED_SIGMA_M, "verified")


def test_missing_needs_a_placed_product_last_seen_before_the_flight() -> None:
    assert rules.can_go_missing(state(t=T0), T0 + 1)
    assert not rules.can_go_missing(state(t=T0 + 2), T0 + 1)
    assert not rules.can_go_missing(state(status="missing"), T0 + DAY)
    assert not rules.can_go_missing(state(status="rejected"), T0 + DAY)
    assert not rules.can_go_missing(ProductState("A", "ok", None, None, None, 3.0, T0, 1, 1), T0 + DAY)


flights = st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(0, 5), st.floats(0.01, 1.0),
                             st.integers(0, 60 * 24 * 30)), min_size=1, max_size=12)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(flights)
def test_merge_invariants(seq) -> None:
    """Trust stays in [0, 5]; time never runs backwards; a moved product sits where it was last seen."""
    p = None
    for k, (x, y, trust, sigma, minute) in enumerate(seq):
        s = Sighting("A", k + 1, T0 + minute * 60.0, x, y, sigma, trust, "ok" if trust >= 2.5 else "verify")
        out = rules.merge(p, s)
        q = out.state
        assert 0.0 <= q.trust <= 5.0
        assert q.status in rules.STATUSES and all(r in rules.REASONS for r, _ in q.reasons)
        if p is not None:
            assert q.last_seen_at >= p.last_seen_at
        if out.applied and out.change == "moved":
            assert (q.x_m, q.y_m) == (x, y) and q.trust == pytest.approx(trust, abs=1e-4)
        if out.applied and out.change is None and p is not None and p.placed:
            # fused: between the two positions
            assert min(p.x_m, x) - 1e-4 <= q.x_m <= max(p.x_m, x) + 1e-4  # stored to 0.1 mm
        p = q
