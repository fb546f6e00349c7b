"""The warehouse's tables (SQLAlchemy Core). Change them only together with a migration in
`warehouse/migrations/versions/`; `tests/warehouse/test_db.py` checks that the two agree.

Times are Unix seconds (UTC) as doubles: the twin's own sightings are Unix seconds, and one
numeric type compares and sorts the same on SQLite and PostgreSQL. Ids (yard, product, drone)
are Text, stored and returned byte for byte.

Evidence and state:

* ``flights`` — one row per stored twin (unique per yard by the SHA-256 of its canonical
  JSON, so a re-sent twin is stored once), with the area the camera saw;
* ``twins`` — the uploaded document itself, compressed, for audit and re-processing;
* ``sightings`` / ``flight_relations`` — what each flight saw, per product and per relation;
* ``products`` / ``relations`` — the yard's current state, merged from every flight
  (`warehouse.rules`), plus the verification queue (``reasons``);
* ``changes`` — per flight, what it changed against the state before it;
* ``verifications`` — what people checked; ``events`` — the append-only log that warehouse
  management systems replay.
"""

from __future__ import annotations

import sqlalchemy as sa

metadata = sa.MetaData(naming_convention={
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
})

Time = sa.Double  # Unix seconds, UTC

yards = sa.Table(
    "yards", metadata,
    sa.Column("id", sa.Text, primary_key=True),
    sa.Column("name", sa.Text, nullable=False),
    sa.Column("geojson", sa.Text, nullable=False),
    sa.Column("origin_lat", sa.Double, nullable=False),
    sa.Column("origin_lon", sa.Double, nullable=False),
    sa.Column("dock_lat", sa.Double, nullable=False),
    sa.Column("dock_lon", sa.Double, nullable=False),
    sa.Column("created_at", Time, nullable=False),
)

tokens = sa.Table(
    "tokens", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("name", sa.Text, nullable=False),
    sa.Column("role", sa.Text, nullable=False),
    sa.Column("token_sha256", sa.Text, nullable=False, unique=True),
    sa.Column("created_at", Time, nullable=False),
    sa.Column("revoked_at", Time, nullable=True),
)

users = sa.Table(
    "users", metadata,
    sa.Column("name", sa.Text, primary_key=True),
    sa.Column("password_hash", sa.Text, nullable=False),
    sa.Column("created_at", Time, nullable=False),
)

web_sessions = sa.Table(
    "web_sessions", metadata,
    sa.Column("id_sha256", sa.Text, primary_key=True),
    sa.Column("principal", sa.Text, nullable=False),
    sa.Column("role", sa.Text, nullable=False),
    sa.Column("csrf", sa.Text, nullable=False),
    sa.Column("created_at", Time, nullable=False),
    sa.Column("expires_at", Time, nullable=False),
)

flights = sa.Table(
    "flights", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("yard_id", sa.Text, sa.ForeignKey("yards.id"), nullable=False),
    sa.Column("twin_sha256", sa.Text, nullable=False),
    sa.Column("drone", sa.Text, nullable=False),
    sa.Column("received_at", Time, nullable=False),
    sa.Column("generated_at", sa.Text, nullable=True),
    sa.Column("started_at", Time, nullable=False),
    sa.Column("ended_at", Time, nullable=False),
    sa.Column("products", sa.Integer, nullable=False),
    sa.Column("relations", sa.Integer, nullable=False),
    sa.Column("frames_processed", sa.Integer, nullable=False),
    sa.Column("seen_area", sa.Text, nullable=True),  # GeoJSON geometry, WGS84
    sa.Column("seen_area_m2", sa.Double, nullable=True),
    sa.Column("moved", sa.Integer, nullable=False, server_default="0"),
    sa.Column("appeared", sa.Integer, nullable=False, server_default="0"),
    sa.Column("missing", sa.Integer, nullable=False, server_default="0"),
    sa.Column("relations_changed", sa.Integer, nullable=False, server_default="0"),
    sa.UniqueConstraint("yard_id", "twin_sha256"),
    sa.Index(None, "yard_id", "id"),
)

twins = sa.Table(
    "twins", metadata,
    sa.Column("flight_id", sa.Integer, sa.ForeignKey("flights.id"), primary_key=True),
    sa.Column("body_zlib", sa.LargeBinary, nullable=False),
)

sightings = sa.Table(
    "sightings", metadata,
    sa.Column("flight_id", sa.Integer, sa.ForeignKey("flights.id"), primary_key=True),
    sa.Column("product_id", sa.Text, primary_key=True),
    sa.Column("yard_id", sa.Text, nullable=False),
    sa.Column("seen_at", Time, nullable=False),
    sa.Column("first_seen_at", Time, nullable=False),
    sa.Column("lat", sa.Double, nullable=True),
    sa.Column("lon", sa.Double, nullable=True),
    sa.Column("x_m", sa.Double, nullable=True),
    sa.Column("y_m", sa.Double, nullable=True),
    sa.Column("sigma_m", sa.Double, nullable=True),
    sa.Column("trust", sa.Double, nullable=False),
    sa.Column("observations", sa.Integer, nullable=False),
    sa.Column("flag", sa.Text, nullable=False),
    sa.Column("spread_m", sa.Double, nullable=True),
    sa.Column("first_sortie", sa.Integer, nullable=True),
    sa.Column("first_waypoint", sa.Integer, nullable=True),
    sa.Column("last_sortie", sa.Integer, nullable=True),
    sa.Column("last_waypoint", sa.Integer, nullable=True),
    sa.Index(None, "yard_id", "product_id", "flight_id"),
)

flight_relations = sa.Table(
    "flight_relations", metadata,
    sa.Column("flight_id", sa.Integer, sa.ForeignKey("flights.id"), primary_key=True),
    sa.Column("from_id", sa.Text, primary_key=True),
    sa.Column("to_id", sa.Text, primary_key=True),
    sa.Column("frame", sa.Text, primary_key=True),
    sa.Column("direction", sa.Text, primary_key=True),
    sa.Column("trust", sa.Double, nullable=False),
    sa.Column("observations", sa.Integer, nullable=False),
)

products = sa.Table(
    "products", metadata,
    sa.Column("yard_id", sa.Text, sa.ForeignKey("yards.id"), primary_key=True),
    sa.Column("product_id", sa.Text, primary_key=True),
    sa.Column("status", sa.Text, nullable=False),
    sa.Column("verify", sa.Boolean, nullable=False),
    sa.Column("reasons", sa.Text, nullable=False),  # JSON list of {"reason", "detail", "flight_id"}
    sa.Column("lat", sa.Double, nullable=True),
    sa.Column("lon", sa.Double, nullable=True),
    sa.Column("x_m", sa.Double, nullable=True),
    sa.Column("y_m", sa.Double, nullable=True),
    sa.Column("sigma_m", sa.Double, nullable=True),
    sa.Column("trust", sa.Double, nullable=False),
    sa.Column("agreeing_flights", sa.Integer, nullable=False),
    sa.Column("flights_seen", sa.Integer, nullable=False),
    sa.Column("first_seen_at", Time, nullable=False),
    sa.Column("first_flight_id", sa.Integer, nullable=False),
    sa.Column("first_sortie", sa.Integer, nullable=True),
    sa.Column("first_waypoint", sa.Integer, nullable=True),
    sa.Column("last_seen_at", Time, nullable=False),
    sa.Column("last_flight_id", sa.Integer, nullable=False),
    sa.Column("last_sortie", sa.Integer, nullable=True),
    sa.Column("last_waypoint", sa.Integer, nullable=True),
    sa.Column("version", sa.Integer, nullable=False),
    sa.Index(None, "yard_id", "status"),
    sa.Index(None, "yard_id", "verify"),
)

relations = sa.Table(
    "relations", metadata,
    sa.Column("yard_id", sa.Text, sa.ForeignKey("yards.id"), primary_key=True),
    sa.Column("from_id", sa.Text, primary_key=True),
    sa.Column("to_id", sa.Text, primary_key=True),
    sa.Column("frame", sa.Text, primary_key=True),
    sa.Column("direction", sa.Text, nullable=False),
    sa.Column("trust", sa.Double, nullable=False),
    sa.Column("observations", sa.Integer, nullable=False),
    sa.Column("flight_id", sa.Integer, nullable=False),
    sa.Index(None, "yard_id", "to_id"),
)

changes = sa.Table(
    "changes", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("flight_id", sa.Integer, sa.ForeignKey("flights.id"), nullable=False),
    sa.Column("kind", sa.Text, nullable=False),  # moved | appeared | missing | relation_changed
    sa.Column("product_id", sa.Text, nullable=False),
    sa.Column("data", sa.Text, nullable=False),  # JSON
    sa.Index(None, "flight_id", "kind"),
)

verifications = sa.Table(
    "verifications", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("yard_id", sa.Text, sa.ForeignKey("yards.id"), nullable=False),
    sa.Column("product_id", sa.Text, nullable=False),
    sa.Column("action", sa.Text, nullable=False),  # confirm | correct | missing | reject
    sa.Column("note", sa.Text, nullable=False),
    sa.Column("lat", sa.Double, nullable=True),
    sa.Column("lon", sa.Double, nullable=True),
    sa.Column("by", sa.Text, nullable=False),
    sa.Column("at", Time, nullable=False),
    sa.Column("after_flight_id", sa.Integer, nullable=True),
    sa.Column("superseded_by_flight_id", sa.Integer, nullable=True),
    sa.Index(None, "yard_id", "product_id"),
)

events = sa.Table(
    "events", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("yard_id", sa.Text, sa.ForeignKey("yards.id"), nullable=False),
    sa.Column("kind", sa.Text, nullable=False),
    sa.Column("product_id", sa.Text, nullable=True),
    sa.Column("flight_id", sa.Integer, nullable=True),
    sa.Column("at", Time, nullable=False),
    sa.Column("data", sa.Text, nullable=False),  # JSON
    sa.Index(None, "yard_id", "id"),
)
