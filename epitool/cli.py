"""The ``epitool`` command line.

Each subcommand lives in its own module under :mod:`epitool.commands` and defines
``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.

What the user sees when something is wrong, decided here once:

- bad input (:class:`epitool.errors.InputError`), a bad option value and an unknown option
  are one line on stderr, ``epitool COMMAND: error: ...``, and exit status 2;
- options named in messages are spelt as on the command line (``--kind images``,
  ``--z-project max``), and inside ``epitool analyze`` a stage's option as
  ``--set stage.option=value`` (:meth:`InputError.render`);
- warnings are one line each on stderr, ``epitool COMMAND: warning: ...`` (no Python
  warning lines with file names and line numbers); the commands also record them in
  ``run.json``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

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


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``epitool CMD: error: ...; see epitool CMD --help``)."""

    def error(self, message):
        prog = self.prog
        self.exit(2, f"{prog}: error: {message}; see {prog} --help\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="epitool",
        description="Analyse epithelial monolayer movies (masks or images) and vertex-model "
                    "simulations: cell shapes, Moran/LISA maps, tracks, glassy dynamics, "
                    "oscillations.",
    )
    parser.add_argument("--version", action="version", version=f"epitool {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        mod = importlib.import_module(f"epitool.commands.{name}")
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _flag_of(name: str) -> str:
    """The flag of a settings field (:func:`epitool.stages.flag_of`)."""
    from .stages import flag_of

    return flag_of(name)


def _cli_message(exc: InputError, command: str | None = None) -> str:
    """The error in command-line syntax.

    Option references (:func:`epitool.errors.opt`) become flags; in ``epitool analyze``
    those of a stage become ``--set stage.option=value`` (the input options stay flags,
    analyze has them). A settings error (:class:`epitool.settings.SettingsError`) begins with
    a reference to its field, so it reads ``--min-area: ...`` here like any other message.
    """
    from dataclasses import fields

    from .stages import ReadSettings

    if command == "analyze" and getattr(exc, "stage", None):
        msg = exc.render("set", flag_of=_flag_of, input_style="cli",
                         input_options={f.name for f in fields(ReadSettings)})
    else:
        msg = exc.render("cli", flag_of=_flag_of)
    return msg


def _unknown_options_message(command: str | None, extra: list[str]) -> str:
    """Unknown arguments; for ``epitool analyze`` a stage option says where it goes."""
    msg = f"unrecognized arguments: {' '.join(extra)}"
    if command != "analyze":
        return msg
    from dataclasses import fields

    from .stages import STAGE_SETTINGS

    hints = []
    for i, tok in enumerate(extra):
        if not tok.startswith("--"):
            continue
        key, _, inline = tok[2:].partition("=")
        name = key.replace("-", "_")
        if name.startswith("no_"):
            name = name[3:]
        stages = [st for st, cls in STAGE_SETTINGS.items() if name in {f.name for f in fields(cls)}]
        if not stages:
            continue
        value = inline or (extra[i + 1] if i + 1 < len(extra) and not extra[i + 1].startswith("--")
                           else "VALUE")
        sets = " or ".join(f"--set {st}.{name}={value}" for st in stages)
        hints.append(f"{tok} is an option of the stage{'s' if len(stages) > 1 else ''} "
                     f"{', '.join(stages)}: in analyze give it as {sets} (or in a [{stages[0]}] "
                     "table of --config)")
    return msg + ("; " + "; ".join(hints) if hints else "")


def warning_text(message) -> str:
    """A warning as one line in command-line syntax (options as flags)."""
    text = message.render("cli", flag_of=_flag_of) if hasattr(message, "render") else str(message)
    return " ".join(text.split())


def _warning_printer(command: str):
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"epitool {command}: warning: {warning_text(message)}", file=sys.stderr)

    return show


def main(argv=None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    command = getattr(args, "command", None)
    if extra:
        prog = f"epitool {command}" if command else "epitool"
        print(f"{prog}: error: {_unknown_options_message(command, extra)}", file=sys.stderr)
        return 2
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 0
    with warnings.catch_warnings():
        # epitool's warnings are shown (every time, one line each), never turned into errors
        from .errors import EpitoolWarning

        warnings.simplefilter("always", EpitoolWarning)
        warnings.showwarning = _warning_printer(command)
        try:
            return int(args._run(args) or 0)
        except InputError as exc:
            print(f"epitool {command}: error: {_cli_message(exc, command)}", file=sys.stderr)
            return 2
        except (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError,
                FileExistsError) as exc:
            where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
            print(f"epitool {command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"epitool {command}: interrupted; no output was written", file=sys.stderr)
            return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
