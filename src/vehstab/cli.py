"""The ``vehstab`` command line.

Every command that uses the vehicle takes ``--params FILE`` (TOML or JSON) and
repeatable ``--set NAME=VALUE``. User errors print one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any, NoReturn

from vehstab._cli_common import UserError

__all__ = ["main", "UserError", "Terminated", "END_SIGNALS"]


# --------------------------------------------------------------------------- parser
class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``vehstab CMD: error: ... (see vehstab CMD --help)``,
    and negative numbers in exponent form (``--delta -1.2e-07``) read as values, not as
    options (Python 3.11's argparse knew only ``-1`` and ``-.5``)."""

    def __init__(self, *a: Any, **kw: Any) -> None:
        super().__init__(*a, **kw)
        import re

        # a number, with an optional unit (-0.86deg, -15mrad, -0.2g): a value, not an option
        self._negative_number_matcher = re.compile(
            r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?[A-Za-z]*$|^-(inf|nan)$")

    def error(self, message: str) -> NoReturn:  # type: ignore[override]
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    from vehstab import __version__

    parser = _Parser(
        prog="vehstab",
        description="Stability of a vehicle that steers and brakes at once (Wang et al. 2023).")
    parser.add_argument("--version", action="version", version=f"vehstab {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    for register in _commands():
        register(sub)
    return parser


def _commands() -> list[Callable[[Any], None]]:
    """Every subcommand, each defined in its own module."""
    from vehstab import (
        _cli_basin,
        _cli_certify,
        _cli_model,
        _cli_mpc,
        _cli_paper,
        _cli_region,
        _cli_verify,
    )

    return [*_cli_model.COMMANDS, *_cli_region.COMMANDS, *_cli_basin.COMMANDS,
            *_cli_verify.COMMANDS, *_cli_mpc.COMMANDS, *_cli_paper.COMMANDS,
            *_cli_certify.COMMANDS]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vehstab`` command; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)  # one line on a parse error (_Parser.error)
    except SystemExit as exc:  # --help, --version (0) or a parse error (2): returned
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    import warnings

    with warnings.catch_warnings(), _ended_by_signals():
        warnings.showwarning = _one_line_warnings(args.command)
        warnings.simplefilter("default")
        return _run(args)


class Terminated(KeyboardInterrupt):
    """A run ended by ``SIGTERM`` or ``SIGHUP``: handled as Ctrl-C is (workers ended, no
    output folder left), with the exit status ``128 + signal``."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


#: Signals that end a run the way Ctrl-C does, and their exit status (128 + signal).
END_SIGNALS = {"SIGTERM": 143, "SIGHUP": 129}


@contextlib.contextmanager
def _ended_by_signals() -> Iterator[None]:
    """SIGTERM and SIGHUP raise :class:`Terminated` in the main thread while the command
    runs (so every ``with`` block cleans up), and are restored afterwards."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        # once: a second signal during the clean-up must not interrupt it
        for name in END_SIGNALS:
            signal.signal(getattr(signal, name), signal.SIG_IGN)
        raise Terminated(signum)

    old = {}
    for name in END_SIGNALS:
        sig = getattr(signal, name, None)
        if sig is not None:
            old[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _one_line_warnings(command: str) -> Callable[..., None]:
    """``warnings.showwarning`` for the CLI: ``vehstab CMD: warning: MESSAGE`` on one line,
    without the file and line that raised it, each message once per run."""
    seen: set[str] = set()

    def show(message: Any, category: Any, filename: str, lineno: int, file: Any = None,
             line: Any = None) -> None:
        text = " ".join(str(message).split())
        if text in seen:
            return
        seen.add(text)
        print(f"vehstab {command}: warning: {text}", file=sys.stderr)

    return show


def _run(args: argparse.Namespace) -> int:
    """Run the parsed command; every way it can end maps to one line and an exit status."""
    try:
        from vehstab._cli_common import resolve_units

        resolve_units(args)  # 30hw, 0.2g -> rad, N m (SI from here on)
        return int(args.func(args))
    except (UserError, ValueError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"vehstab {args.command}: error: {msg} (see vehstab {args.command} --help)",
              file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader went away (`... | head`): quietly
        import os

        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except OSError:
            pass
        return 141
    except OSError as exc:
        print(f"vehstab {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # a solver that did not converge: not the user's fault
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"vehstab {args.command}: solver failed: {msg}", file=sys.stderr)
        return 1
    except Terminated as exc:
        import signal

        name = signal.Signals(exc.signum).name
        print(f"vehstab {args.command}: ended by {name}; workers stopped, no output written",
              file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("vehstab: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
