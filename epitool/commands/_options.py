"""Command-line options generated from the settings dataclasses (:mod:`epitool.settings`).

The only place where a settings field becomes an argparse option: the flag is ``--`` plus
the field name with dashes, the type and choices come from the annotation and the
declaration, the help text and the default shown are the declaration's; booleans become
``--x/--no-x`` pairs. Every argparse default is ``None``, so :func:`from_namespace` knows
which options were given and leaves the others at the dataclass default.
"""

from __future__ import annotations

import argparse
from dataclasses import MISSING, fields
from typing import Any

from ..settings import _hints, _unpack, build, flag

def add_arguments(parser, cls, *, group_title: str | None = None, exclude=(), required=()):
    """Add one command-line option per field of ``cls`` (generated: flag, type, help,
    default shown from the dataclass). Every option's argparse default is ``None`` so that
    :func:`from_namespace` knows what was given; ``required`` fields must be given."""
    target = parser.add_argument_group(group_title) if group_title else parser
    hints = _hints(cls)
    for f in fields(cls):
        if f.name in exclude or not f.metadata.get("cli", True):
            continue
        m = f.metadata
        base, optional, elem = _unpack(hints[f.name])
        help_text = m.get("help", "")
        if f.default not in (None, MISSING) and base is not bool:
            shown = ",".join(map(str, f.default)) if isinstance(f.default, tuple) else f.default
            help_text += f" (default {shown})"
        kw: dict[str, Any] = {"dest": f.name, "default": None, "help": help_text}
        if base is bool:
            kw["action"] = argparse.BooleanOptionalAction
            kw["help"] = help_text + (" (default: on)" if f.default else " (default: off)")
        else:
            conv = m.get("parse") or (elem if base is tuple else base)
            kw["type"] = _cli_type(f, conv)
            if m.get("choices"):
                kw["choices"] = m["choices"]
            if base is tuple and m.get("parse") is None:   # a parser reads one token itself
                kw["nargs"] = m.get("nargs") or "+"
            kw["metavar"] = m.get("metavar") or (None if m.get("choices") else f.name.upper())
            if f.name in required:
                kw["required"] = True
        target.add_argument(flag(f), **kw)
    return target


def _cli_type(f, conv):
    def parse(text):
        try:
            return conv(text)
        except (TypeError, ValueError) as exc:
            raise argparse.ArgumentTypeError(f"{text!r} is not a valid value ({exc})") from None

    parse.__name__ = getattr(conv, "__name__", "value")
    return parse



def from_namespace(cls, ns: argparse.Namespace, **fixed):
    """Settings from parsed command-line options made by :func:`add_arguments`; options not
    given on the command line keep the dataclass default. ``fixed`` overrides fields."""
    values = {}
    for f in fields(cls):
        if f.name in fixed:
            values[f.name] = fixed[f.name]
        elif f.metadata.get("cli", True) and getattr(ns, f.name, None) is not None:
            values[f.name] = getattr(ns, f.name)
    return build(cls, values, style="cli")


