"""`yard-warehouse`: serve, migrate, token add, user add, yard add.

Exit codes: 0 done, 1 failure (the database cannot be reached), 2 bad input (a bad file, id,
option or URL, an unmigrated database for `serve`).
"""

from __future__ import annotations

import argparse
import getpass
import logging
import os
import sys
import time
from pathlib import Path

from warehouse.db import DEFAULT_DB_URL
from warehouse.errors import BadInput, DatabaseError, NotMigrated, WarehouseError

log = logging.getLogger("warehouse")
DB_ENV = "YARDSCAN_WAREHOUSE_DB"


def _db_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--db", default=os.environ.get(DB_ENV, DEFAULT_DB_URL),
                   help=f"database URL: sqlite:///FILE or postgresql+psycopg://USER@HOST/DB "
                        f"(default ${DB_ENV} or {DEFAULT_DB_URL}, relative to the working folder)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="yard-warehouse", description="The yardscan warehouse: receives the drones' "
                                 "twins, keeps the yard's history, and serves the API and the operator's pages.")
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("serve", help="serve the API and the pages")
    _db_arg(p)
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; 0.0.0.0 for every "
                   "interface, which needs --tls-cert or a TLS proxy in front)")
    p.add_argument("--port", type=int, default=8080, help="TCP port (default 8080)")
    p.add_argument("--max-upload-mb", type=int, default=64, help="largest twin accepted (default 64 MiB; 413 above)")
    p.add_argument("--tls-cert", type=Path, default=None, help="serve HTTPS with this certificate (PEM)")
    p.add_argument("--tls-key", type=Path, default=None, help="the certificate's private key (PEM)")
    p.set_defaults(run=cmd_serve)

    p = sub.add_parser("migrate", help="create or upgrade the database schema (Alembic)")
    _db_arg(p)
    p.set_defaults(run=cmd_migrate)

    p = sub.add_parser("token", help="API tokens")
    tsub = p.add_subparsers(dest="token_command", required=True)
    t = tsub.add_parser("add", help="create a token and print it once (only its hash is stored)")
    t.add_argument("name", help="who uses it: the drone's or the integration's name")
    t.add_argument("--role", required=True, choices=("drone", "operator"),
                   help="drone: may upload twins; operator: may read everything and verify products")
    _db_arg(t)
    t.set_defaults(run=cmd_token_add)

    p = sub.add_parser("user", help="operators who sign in to the pages with a password")
    usub = p.add_subparsers(dest="user_command", required=True)
    u = usub.add_parser("add", help="add an operator; the password is read from the terminal or stdin")
    u.add_argument("name")
    u.add_argument("--password-stdin", action="store_true", help="read the password from the first line of stdin")
    _db_arg(u)
    u.set_defaults(run=cmd_user_add)

    p = sub.add_parser("yard", help="yards")
    ysub = p.add_subparsers(dest="yard_command", required=True)
    y = ysub.add_parser("add", help="register a yard from the planner's GeoJSON")
    y.add_argument("geojson", type=Path, help="the yard GeoJSON (as yard-plan plan reads it)")
    y.add_argument("--id", required=True, dest="yard_id", help="the yard's id in URLs, e.g. 'north'")
    y.add_argument("--replace", action="store_true", help="update the outline of an existing yard")
    _db_arg(y)
    y.set_defaults(run=cmd_yard_add)
    return ap


def cmd_migrate(args: argparse.Namespace) -> int:
    from warehouse.db import describe, migrate

    before, after = migrate(args.db)
    if before == after:
        print(f"{describe(args.db)} is at revision {after} already")
    else:
        print(f"{describe(args.db)}: migrated from {before or 'empty'} to revision {after}")
    return 0


def _open(url: str):  # type: ignore[no-untyped-def]
    from warehouse.db import Database

    return Database(url)


def cmd_token_add(args: argparse.Namespace) -> int:
    from warehouse.auth import add_token

    db = _open(args.db)
    try:
        with db.write() as conn:
            token = add_token(conn, args.name, args.role, time.time())
    finally:
        db.close()
    print(token)
    print(f"token for {args.name!r} ({args.role}); shown only now, only its hash is stored", file=sys.stderr)
    return 0


def cmd_user_add(args: argparse.Namespace) -> int:
    from warehouse.auth import add_user

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\r\n")
    else:
        # Without a terminal getpass would echo the password, or end in EOFError.
        if not sys.stdin.isatty():
            raise BadInput("no terminal to ask the password at: pipe it in with --password-stdin")
        password = getpass.getpass(f"password for {args.name}: ")
        again = getpass.getpass("again: ")
        if again != password:
            raise BadInput("the two passwords differ")
    db = _open(args.db)
    try:
        with db.write() as conn:
            add_user(conn, args.name, password, time.time())
    finally:
        db.close()
    print(f"operator {args.name!r} added")
    return 0


def cmd_yard_add(args: argparse.Namespace) -> int:
    from warehouse.yards import add_yard

    db = _open(args.db)
    try:
        with db.write() as conn:
            yard = add_yard(conn, args.yard_id, args.geojson, time.time(), replace=args.replace)
    finally:
        db.close()
    print(f"yard {args.yard_id!r} ({yard.name}): {yard.area_m2:.0f} m², {len(yard.obstacles)} obstacle(s); "
          f"twins go to /api/v1/yards/{args.yard_id}/twins")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from scanner.upload import is_loopback_host
    from warehouse.api.app import Settings, create_app
    from warehouse.db import Database

    if not 0 < args.port < 65536:
        raise BadInput("--port must lie in 1..65535")
    if (args.tls_cert is None) != (args.tls_key is None):
        raise BadInput("--tls-cert and --tls-key go together")
    if not is_loopback_host(args.host) and args.tls_cert is None:
        log.warning("serving plain HTTP on %s: tokens and sessions cross the network in the clear; "
                    "use --tls-cert/--tls-key or a TLS proxy", args.host)
    db = Database(args.db)  # refuses an unmigrated database with one line
    app = create_app(Settings(db_url=args.db, max_upload_bytes=args.max_upload_mb * 2**20), db=db)
    scheme = "https" if args.tls_cert else "http"
    print(f"yard-warehouse serving on {scheme}://{args.host}:{args.port}/ (API under /api/v1)", flush=True)
    try:
        uvicorn.run(app, host=args.host, port=args.port, log_level="warning", proxy_headers=False,
                    ssl_certfile=str(args.tls_cert) if args.tls_cert else None,
                    ssl_keyfile=str(args.tls_key) if args.tls_key else None, timeout_graceful_shutdown=10)
    finally:
        db.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)
    try:
        return int(args.run(args))
    except NotMigrated as exc:
        print(f"yard-warehouse: {exc.message}", file=sys.stderr)
        return 2
    except DatabaseError as exc:
        print(f"yard-warehouse: {exc.message}", file=sys.stderr)
        return 1
    except WarehouseError as exc:
        print(f"yard-warehouse: {exc.message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
