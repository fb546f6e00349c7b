"""`yard-sitl`: the simulator's command line. Each command group registers its own subparser.

Only this module turns `SitlError`s into one-line messages and exit codes:
2 for bad input (`ScenarioError`), 1 for any other simulator failure, 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from sitl import cli_demo, cli_px4, cli_scene, cli_vehicle
from sitl.errors import ScenarioError, SitlError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="yard-sitl", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (cli_vehicle, cli_scene, cli_demo, cli_px4):
        module.add_parsers(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    try:
        return int(args.run(args) or 0)
    except ScenarioError as exc:
        print(f"yard-sitl: error: {exc}", file=sys.stderr)
        return 2
    except SitlError as exc:
        print(f"yard-sitl: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
