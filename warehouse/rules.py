"""How flights merge into the yard's state: pure functions on immutable values.

Each flight gives, per product, one `Sighting` (the twin's product: position in the yard's
local frame, sigma, trust, time). The yard keeps, per product, one `ProductState`. For a
sighting `s` of a product in state `p` (see docs/warehouse.md for the reasoning):

* **New id** → ``appeared``; the state is the sighting (status ``new``).
* **The same sighting again** (same last-seen time, a later twin of one daemon session: the
  daemon uploads its whole twin after every sortie) → the newer twin's position and trust
  replace the older's; it is not a second, agreeing flight.
* **Older than the state** (a flight uploaded late) → kept in the history only; the state
  does not go back in time. Only the same-id-at-two-places check looks at it.
* **Moved**: the two positions are farther apart than
  ``moved_threshold_m = max(MOVE_MIN_M, MOVE_SIGMA_K · sqrt(σ_p² + σ_s²))``. The sighting
  wins outright: its position, its sigma, its own trust (a moved stack starts over).
* **Unchanged**: the position becomes the inverse-variance mean of the two (sigma shrinks,
  floored at SIGMA_FLOOR_M) and trust grows with the agreeing flight:
  ``t = max(decay(p.trust, age), s.trust)``, then ``t += FLIGHT_GAIN · (5 − t)``, where
  ``decay(t, age) = t · 2^(−age / TRUST_HALF_LIFE_S)``: an old belief counts for less the longer
  nobody has looked, and a flight can only raise trust above its own by agreeing with it.
* **Two places**: two sightings of one id from different flights less than
  TWO_PLACES_WINDOW_S apart but farther apart than the moved threshold cannot both be right
  (a forklift does not move a stack between two drones' passes an hour apart often enough to
  trust it): the newer one wins the position, and the product is queued (``two_places``).

A product the state knows, not sighted by a flight, whose position lies at least
MISSING_MARGIN_M inside that flight's seen area and which was last seen before the flight,
is ``missing``. Outside the seen area nothing is concluded, which is what lets two drones
sweep different halves of the yard in the same hour: each flight speaks only for the ground
its camera saw.

Verifications by a person set the status to ``verified`` (confirm, correct), ``missing`` or
``rejected``; they hold until a later flight contradicts them (moved, missing, low trust, two
places), and a rejected id stays rejected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

PHI_MAX = 5.0
MOVE_MIN_M = 0.5
MOVE_SIGMA_K = 3.0
DEFAULT_SIGMA_M = 0.5  # a sighting without sigma (a twin without layout): GNSS-grade
SIGMA_FLOOR_M = 0.02
FLIGHT_GAIN = 0.25
TRUST_HALF_LIFE_S = 14 * 86400.0
TWO_PLACES_WINDOW_S = 3600.0
TWO_PLACES_SPREAD_M = 2.0  # one flight's own fixes of one id spread wider than this: two places
MISSING_MARGIN_M = 0.5
VERIFIED_SIGMA_M = 0.1  # a position a person corrected on the map

STATUSES = ("new", "ok", "moved", "missing", "verified", "rejected")
REASONS = ("low_trust", "moved", "missing", "two_places", "relation_conflict")
ACTIONS = ("confirm", "correct", "missing", "reject")


@dataclass(frozen=True)
class Sighting:
    """One flight's view of one product, in the yard's local frame (x east, y north, metres)."""

    product_id: str
    flight_id: int
    seen_at: float
    x_m: float | None
    y_m: float | None
    sigma_m: float | None
    trust: float
    flag: str  # the twin's own: "ok" or "verify"
    spread_m: float | None = None

    @property
    def placed(self) -> bool:
        return self.x_m is not None and self.y_m is not None


@dataclass(frozen=True)
class ProductState:
    """The yard's current belief about one product."""

    product_id: str
    status: str
    x_m: float | None
    y_m: float | None
    sigma_m: float | None
    trust: float
    last_seen_at: float
    last_flight_id: int
    agreeing_flights: int
    reasons: tuple[tuple[str, str], ...] = ()

    @property
    def placed(self) -> bool:
        return self.x_m is not None and self.y_m is not None


@dataclass(frozen=True)
class Outcome:
    """What one sighting did: the new state (or the old one), and the change it makes."""

    state: ProductState
    change: str | None  # "appeared", "moved", "reappeared" or None
    distance_m: float | None = None
    applied: bool = True  # False: an older sighting, kept in the history only


def sigma_of(sigma_m: float | None) -> float:
    return DEFAULT_SIGMA_M if sigma_m is None else max(float(sigma_m), SIGMA_FLOOR_M)


def moved_threshold_m(sigma_a_m: float | None, sigma_b_m: float | None) -> float:
    """The distance beyond which two positions of one product mean it was moved."""
    return max(MOVE_MIN_M, MOVE_SIGMA_K * math.hypot(sigma_of(sigma_a_m), sigma_of(sigma_b_m)))


def decayed_trust(trust: float, age_s: float) -> float:
    """`trust` after `age_s` without a sighting: half its value every TRUST_HALF_LIFE_S."""
    return float(trust) * 0.5 ** (max(0.0, age_s) / TRUST_HALF_LIFE_S)


def agreeing_trust(old_trust: float, age_s: float, new_trust: float) -> float:
    """Trust after a flight that agrees with the state (see the module docstring)."""
    t = max(decayed_trust(old_trust, age_s), float(new_trust))
    return round(min(PHI_MAX, t + FLIGHT_GAIN * (PHI_MAX - t)), 4)


def distance_m(ax: float, ay: float, bx: float, by: float) -> float:
    return math.hypot(bx - ax, by - ay)


def bearing_deg(ax: float, ay: float, bx: float, by: float) -> float:
    """Compass bearing from a to b in the local frame (0 = north, 90 = east), in [0, 360)."""
    bearing = round(math.degrees(math.atan2(bx - ax, by - ay)) % 360.0, 2)
    return 0.0 if bearing >= 360.0 else bearing  # a hair west of north rounds to 360


COMPASS = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")


def compass(bearing: float) -> str:
    return COMPASS[int(((bearing % 360.0) + 22.5) // 45.0) % 8]


def fresh_state(s: Sighting) -> ProductState:
    return ProductState(s.product_id, "new", s.x_m, s.y_m, s.sigma_m, round(float(s.trust), 4), s.seen_at,
                        s.flight_id, 1)


def sighting_reasons(s: Sighting) -> list[tuple[str, str]]:
    """The queue reasons one sighting raises on its own."""
    out = []
    if s.flag == "verify":
        out.append(("low_trust", f"trust {s.trust:.1f} in flight {s.flight_id}"))
    if s.spread_m is not None and s.spread_m > TWO_PLACES_SPREAD_M:
        out.append(("two_places", f"flight {s.flight_id} saw this id at places {s.spread_m:.1f} m apart"))
    return out


def merge(p: ProductState | None, s: Sighting) -> Outcome:
    """The state after sighting `s` (see the module docstring)."""
    if p is None:
        return Outcome(replace(fresh_state(s), reasons=tuple(sighting_reasons(s))), "appeared")
    if s.seen_at < p.last_seen_at:
        return _late(p, s)
    reasons = sighting_reasons(s)
    if s.seen_at == p.last_seen_at and s.flight_id != p.last_flight_id:
        return _repeated(p, s, reasons)
    d = distance_m(p.x_m, p.y_m, s.x_m, s.y_m) if p.placed and s.placed else None
    far = d is not None and d > moved_threshold_m(p.sigma_m, s.sigma_m)
    if p.status == "rejected":  # a wrong id stays wrong; the sighting only updates where it is
        return Outcome(replace(p, x_m=s.x_m if s.placed else p.x_m, y_m=s.y_m if s.placed else p.y_m,
                               sigma_m=s.sigma_m if s.placed else p.sigma_m, last_seen_at=s.seen_at,
                               last_flight_id=s.flight_id), None, d)
    if far:
        close_in_time = s.seen_at - p.last_seen_at < TWO_PLACES_WINDOW_S and s.flight_id != p.last_flight_id
        if close_in_time:
            reasons.append(("two_places", f"seen {d:.1f} m apart by flights {p.last_flight_id} and "
                                          f"{s.flight_id} within {TWO_PLACES_WINDOW_S / 3600:.0f} h"))
        else:
            reasons.append(("moved", f"{d:.1f} m since flight {p.last_flight_id}"))
        state = ProductState(p.product_id, "moved", s.x_m, s.y_m, s.sigma_m, round(float(s.trust), 4),
                             s.seen_at, s.flight_id, 1, tuple(reasons))
        return Outcome(state, "reappeared" if p.status == "missing" else "moved", d)
    x, y, sigma = _fuse(p, s)
    trust = agreeing_trust(p.trust, s.seen_at - p.last_seen_at, s.trust)
    contradicted = bool(reasons)
    if p.status == "verified" and not contradicted:
        status = "verified"
    else:
        status = "ok"
    state = ProductState(p.product_id, status, x, y, sigma, trust, s.seen_at, s.flight_id,
                         p.agreeing_flights + 1, tuple(reasons))
    return Outcome(state, "reappeared" if p.status == "missing" else None, d)


def _repeated(p: ProductState, s: Sighting, reasons: list[tuple[str, str]]) -> Outcome:
    """The same sighting in a later twin: the daemon uploads its whole twin after every sortie,
    so a product seen in the first sortie comes again, with the same last-seen time, in the
    twin of the second. It is no second flight agreeing: the newer twin's position and trust
    (solved with more neighbours) replace the older's, and nothing counts twice."""
    state = replace(p, x_m=s.x_m if s.placed else p.x_m, y_m=s.y_m if s.placed else p.y_m,
                    sigma_m=s.sigma_m if s.placed else p.sigma_m,
                    trust=round(float(s.trust), 4) if p.agreeing_flights <= 1 else p.trust,
                    last_flight_id=s.flight_id,
                    reasons=tuple(r for r in p.reasons if r[0] not in ("low_trust", "two_places")) + tuple(reasons))
    return Outcome(state, None, None)


def _late(p: ProductState, s: Sighting) -> Outcome:
    """An older sighting than the state: only a two-places conflict can come of it."""
    if p.placed and s.placed and s.flight_id != p.last_flight_id and p.last_seen_at - s.seen_at < TWO_PLACES_WINDOW_S:
        d = distance_m(p.x_m, p.y_m, s.x_m, s.y_m)
        if d > moved_threshold_m(p.sigma_m, s.sigma_m):
            why = ("two_places", f"seen {d:.1f} m apart by flights {s.flight_id} and {p.last_flight_id} "
                                 f"within {TWO_PLACES_WINDOW_S / 3600:.0f} h")
            return Outcome(replace(p, reasons=p.reasons + (why,)), None, d, applied=False)
    return Outcome(p, None, None, applied=False)


def _fuse(p: ProductState, s: Sighting) -> tuple[float | None, float | None, float | None]:
    """Inverse-variance mean of two agreeing positions (either alone if the other is unplaced)."""
    if not s.placed:
        return p.x_m, p.y_m, p.sigma_m
    if not p.placed:
        return s.x_m, s.y_m, s.sigma_m
    wa, wb = 1.0 / sigma_of(p.sigma_m) ** 2, 1.0 / sigma_of(s.sigma_m) ** 2
    x = (p.x_m * wa + s.x_m * wb) / (wa + wb)
    y = (p.y_m * wa + s.y_m * wb) / (wa + wb)
    return round(x, 4), round(y, 4), round(max(SIGMA_FLOOR_M, math.sqrt(1.0 / (wa + wb))), 4)


def missing_state(p: ProductState, flight_id: int) -> ProductState:
    """`p` after a flight that looked at its position and did not see it."""
    why = ("missing", f"not seen by flight {flight_id}, which looked at its last position")
    return replace(p, status="missing", reasons=(why,))


def can_go_missing(p: ProductState, flight_seen_at: float) -> bool:
    """Whether a flight at `flight_seen_at` may declare `p` missing (inside its area is checked apart)."""
    return p.placed and p.status not in ("missing", "rejected") and p.last_seen_at < flight_seen_at


def verified_state(p: ProductState, action: str, x_m: float | None = None, y_m: float | None = None) -> ProductState:
    """`p` after a person's verification `action` (one of ACTIONS)."""
    if action == "confirm":
        return replace(p, status="verified", reasons=())
    if action == "correct":
        assert x_m is not None and y_m is not None
        return replace(p, status="verified", x_m=round(x_m, 4), y_m=round(y_m, 4), sigma_m=VERIFIED_SIGMA_M,
                       reasons=())
    if action == "missing":
        return replace(p, status="missing", reasons=())
    if action == "reject":
        return replace(p, status="rejected", reasons=())
    raise ValueError(f"unknown verification action {action!r}")
