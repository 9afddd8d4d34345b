"""The ``vehstab`` command line.

Every command that uses the vehicle takes ``--params FILE`` (TOML or JSON) and
repeatable ``--set NAME=VALUE``. User errors print one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any

from vehstab._cli_common import UserError

__all__ = ["main", "UserError"]


# --------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    from vehstab import __version__

    parser = argparse.ArgumentParser(
        prog="vehstab",
        description="Stability of a vehicle that steers and brakes at once (Wang et al. 2023).")
    parser.add_argument("--version", action="version", version=f"vehstab {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    for register in _commands():
        register(sub)
    return parser


def _commands() -> list[Callable[[Any], None]]:
    """Every subcommand, each defined in its own module."""
    from vehstab import _cli_model, _cli_mpc, _cli_region, _cli_verify

    return [*_cli_model.COMMANDS, *_cli_region.COMMANDS, *_cli_verify.COMMANDS,
            *_cli_mpc.COMMANDS]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vehstab`` command; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)  # argparse itself exits 2 with one usage line on error
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args))
    except (UserError, ValueError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"vehstab {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"vehstab {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # a solver that did not converge: not the user's fault
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"vehstab {args.command}: solver failed: {msg}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("vehstab: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
