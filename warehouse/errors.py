"""The warehouse's one error hierarchy. Only the HTTP layer and the CLI turn these into
statuses, messages and exit codes (`http_status` is the status the API answers with)."""

from __future__ import annotations


class WarehouseError(Exception):
    """Base of every error the warehouse raises on purpose."""

    http_status = 400

    def __init__(self, message: str, *, path: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.path = path  # JSON Pointer of the offending member, for schema violations


class BadInput(WarehouseError):
    """A request or file that cannot be used as given (exit code 2 on the command line)."""


class BadTwinBody(BadInput):
    """An uploaded twin that is not a valid yardscan.twin/1 document."""

    http_status = 422


class BadYardFile(BadInput):
    """A yard GeoJSON the planner cannot read."""


class NotFound(WarehouseError):
    http_status = 404


class Conflict(WarehouseError):
    http_status = 409


class Unauthorized(WarehouseError):
    http_status = 401


class Forbidden(WarehouseError):
    http_status = 403


class PreconditionFailed(WarehouseError):
    """The client's ETag no longer matches: someone changed the resource meanwhile."""

    http_status = 412


class PreconditionRequired(WarehouseError):
    http_status = 428


class PayloadTooLarge(WarehouseError):
    http_status = 413


class UnsupportedMediaType(WarehouseError):
    http_status = 415


class RequestTimeout(WarehouseError):
    """The client stopped sending its body before it was complete."""

    http_status = 408


class DatabaseError(WarehouseError):
    """The database cannot be reached, is of an unknown kind, or is not migrated."""

    http_status = 503


class NotMigrated(DatabaseError):
    """The database exists but its schema is not at the migrations' head."""
