"""`artgen`: the parser of every command group, and the handling of errors."""
from __future__ import annotations

import argparse
import sys

from artgen import __version__
from artgen.cli import assets, build, data, larm, recon
from artgen.errors import ArtgenError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="artgen", description="Articulated-object training data for LARM.")
    parser.add_argument("--version", action="version", version=f"artgen {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for group in (assets, build, data, recon, larm):
        group.add_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:   # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except (ArtgenError, ValueError, KeyError, FileNotFoundError, FileExistsError) as e:
        message = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"artgen: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
