"""The ``epitool`` command line.

Each subcommand lives in its own module under :mod:`epitool.commands` and defines
``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``. Bad input
(:class:`epitool.errors.InputError`) becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ._version import __version__
from .errors import InputError

#: subcommand modules, in the order ``epitool --help`` lists them
COMMANDS = (
    "measure",
    "segment",
    "lisa",
    "simulate",
    "sweep",
    "track",
    "dynamics",
    "oscillations",
    "analyze",
    "demo",
    "bench",
    "figure",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="epitool",
        description="Analyse epithelial monolayer movies (masks or images) and vertex-model "
                    "simulations: cell shapes, Moran/LISA maps, tracks, glassy dynamics, "
                    "oscillations.",
    )
    parser.add_argument("--version", action="version", version=f"epitool {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        mod = importlib.import_module(f"epitool.commands.{name}")
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _cli_message(exc: InputError) -> str:
    """A settings error raised at run time names its field the Python way (``min_area``);
    on the command line it is the flag (``--min-area``)."""
    from .settings import SettingsError

    msg = str(exc)
    if isinstance(exc, SettingsError) and msg.startswith(exc.field + ":"):
        msg = "--" + exc.field.replace("_", "-") + msg[len(exc.field):]
    return msg


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 0
    try:
        return int(args._run(args) or 0)
    except InputError as exc:
        print(f"epitool {args.command}: error: {_cli_message(exc)}", file=sys.stderr)
        return 2
    except (FileNotFoundError, PermissionError, IsADirectoryError) as exc:
        print(f"epitool {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"epitool {args.command}: interrupted; no output was written", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
