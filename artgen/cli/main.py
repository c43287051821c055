"""`artgen`: the parser of every command group, and the handling of errors."""
from __future__ import annotations

import argparse
import signal
import sys
import threading

from artgen import __version__
from artgen.cli import assets, build, capture, data, larm, recon, view
from artgen.cli.common import INTERRUPTED
from artgen.errors import STORAGE_ERRNOS, ArtgenError, Terminated


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="artgen", description="Articulated-object training data for LARM.")
    parser.add_argument("--version", action="version", version=f"artgen {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for group in (assets, build, data, recon, larm, view, capture):
        group.add_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run a command. artgen's own errors and the operating system's (a missing file, a
    full disk) end as one line on stderr and exit 2 (bad input) or 3 (the machine: no
    space, no permission, a folder another build holds); anything else is a bug and
    shows its traceback."""
    args = build_parser().parse_args(argv)
    on_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if on_main else None
    INTERRUPTED.clear()
    interrupt = signal.signal(signal.SIGINT, _interrupt) if on_main else None
    try:
        return args.func(args)
    except Terminated:
        print("artgen: stopped by SIGTERM", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("artgen: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:   # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except ArtgenError as e:
        print(f"artgen: error: {e}", file=sys.stderr)
        return e.exit_code
    except OSError as e:
        print(f"artgen: error: {e}", file=sys.stderr)
        return 3 if e.errno in STORAGE_ERRNOS else 2
    finally:
        if on_main:
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
            signal.signal(signal.SIGINT, signal.default_int_handler if interrupt is None
                          else interrupt)


def _interrupt(signum, frame) -> None:
    """Ctrl-C: KeyboardInterrupt, as Python's own, and remembered (INTERRUPTED)."""
    INTERRUPTED.set()
    raise KeyboardInterrupt


def _terminate(signum, frame) -> None:
    """SIGTERM unwinds the command as Ctrl-C does (leases released, workers ended)."""
    raise Terminated()


if __name__ == "__main__":
    sys.exit(main())
