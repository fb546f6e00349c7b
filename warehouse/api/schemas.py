"""Request and response bodies at the API's edge (pydantic), as the OpenAPI document shows them."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class Error(BaseModel):
    detail: str = Field(description="One line saying what is wrong.")
    path: str | None = Field(None, description="JSON Pointer of the offending member (schema violations).")


class FlightStored(BaseModel):
    flight_id: int


class VerificationIn(BaseModel):
    """A person's verdict on one product. Send the product's ETag in If-Match."""

    model_config = ConfigDict(extra="forbid")
    action: Literal["confirm", "correct", "missing", "reject"]
    note: str = Field("", max_length=2000)
    lat: float | None = Field(None, ge=-90, le=90, description="With 'correct': the product's latitude.")
    lon: float | None = Field(None, ge=-180, le=180, description="With 'correct': the product's longitude.")


class Seen(BaseModel):
    at: str | None
    flight_id: int | None
    sortie: int | None
    waypoint: int | None


class Reason(BaseModel):
    reason: Literal["low_trust", "moved", "missing", "two_places", "relation_conflict"]
    detail: str


class Product(BaseModel):
    id: str
    status: Literal["new", "ok", "moved", "missing", "verified", "rejected"]
    verify: bool = Field(description="In the verification queue (it has reasons).")
    reasons: list[Reason]
    trust: float = Field(ge=0, le=5)
    lat: float | None
    lon: float | None
    x_m: float | None = Field(description="Metres east of the yard's origin.")
    y_m: float | None = Field(description="Metres north of the yard's origin.")
    sigma_m: float | None
    first_seen: Seen
    last_seen: Seen
    flights_seen: int
    agreeing_flights: int
    version: int


class ProductPage(BaseModel):
    items: list[Product]
    next_cursor: str | None


class Page(BaseModel):
    items: list[dict[str, Any]]
    next_cursor: str | None
