"""Settings dataclasses: one declaration per stage, every front end generated from it.

A stage's options are the fields of a frozen dataclass (:mod:`epitool.stages`); each field
is declared with :func:`option`, which records its single default, its help text and,
optionally, its limits and choices. From that one declaration this module derives

- the validation of a value, with the option named in the syntax of the interface that
  gave it (``--min-iou`` on the command line, ``[dynamics] min_iou`` in a TOML file,
  ``min_iou`` in Python): :func:`build`, :func:`from_mapping`;
- the command-line options of a subcommand (:func:`epitool.commands._options.add_arguments`,
  kept with the other argparse code): flag ``--name-of-field``, type, default and help,
  booleans as ``--x/--no-x`` pairs;
- the list of TOML keys that ``epitool analyze --help`` prints (:func:`describe`);
- the stage cache key: a hash of the values with sorted keys (:func:`settings_key`), so the
  order of the keys in a TOML table never matters.

Decisions: an unknown key is an error that names the closest valid keys; a value of the
wrong type is an error, except that an integer is accepted for a float field and a list
for a tuple field (TOML has no tuples); ``None`` is allowed only where the annotation says
``| None``.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import types
import typing
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, Callable

from .errors import InputError, opt

__all__ = ["option", "SettingsError", "build", "from_mapping", "describe", "settings_key", "to_dict", "parse_override", "flag"]


def option(default: Any = MISSING, help: str = "", *, choices=None, minimum=None, maximum=None,
           exclusive_minimum: bool = False, metavar: str | None = None, cli: bool = True,
           flag_name: str | None = None, nargs=None, key: bool = True,
           parse: Callable[[str], Any] | None = None):
    """Declare a settings field.

    Parameters
    ----------
    default : object
        The option's one default (``None`` = decided at run time, as the help says).
    help : str
        One-sentence help text, shared by the CLI, the TOML key list and the docstrings.
    choices : sequence, optional
        The allowed values.
    minimum, maximum : float, optional
        Limits (inclusive; ``exclusive_minimum=True`` makes the minimum exclusive).
    metavar, nargs : optional
        Command-line display and arity (``nargs="+"`` for tuple fields).
    cli : bool
        ``False`` keeps the field out of generated command lines (Python/TOML only).
    flag_name : str, optional
        The command-line flag when it is not ``--`` + the field name with dashes.
    key : bool
        ``False`` leaves the field out of the stage's cache key (it cannot change results,
        e.g. a figure toggle that only affects which files are drawn is still part of it;
        use only for pure presentation such as progress output).
    parse : callable, optional
        Converts a command-line string (e.g. ``"2:30:200"``) to the field's value.
    """
    meta = {"help": help, "choices": tuple(choices) if choices is not None else None,
            "minimum": minimum, "maximum": maximum, "exclusive_minimum": exclusive_minimum,
            "metavar": metavar, "cli": cli, "flag": flag_name, "nargs": nargs, "key": key,
            "parse": parse}
    if isinstance(default, (list, dict, set)):
        raise TypeError("settings defaults must be immutable (use a tuple)")
    return field(default=default, metadata=meta)


class SettingsError(InputError):
    """A bad settings value; :attr:`field` names the field, :attr:`reason` says what is wrong.

    Front ends re-raise it with the option spelt their way (:meth:`rename`).
    """

    def __init__(self, field_name: str, reason: str, display: str | None = None):
        self.field = field_name
        self.reason = reason
        # without a display name the field is an option reference (epitool.errors.opt), so
        # every front end spells it its own way: min_area, --min-area, [lisa] min_area
        super().__init__(f"{display if display is not None else opt(field_name)}: {reason}")

    def rename(self, display: str) -> "SettingsError":
        return SettingsError(self.field, self.reason, display)


def flag(f: dataclasses.Field) -> str:
    """The command-line flag of a field (``min_iou`` -> ``--min-iou``)."""
    return f.metadata.get("flag") or "--" + f.name.replace("_", "-")


# --------------------------------------------------------------------------- types
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def _unpack(tp):
    """(base type, optional?, tuple element type or None)."""
    optional = False
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = len(args) < len(typing.get_args(tp))
        tp = args[0] if len(args) == 1 else tp
        origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        return tuple, optional, (args[0] if args else str)
    return tp, optional, None


def _type_name(tp) -> str:
    base, opt, elem = _unpack(tp)
    name = f"list of {elem.__name__}" if base is tuple else getattr(base, "__name__", str(base))
    return name + (" or none" if opt else "")


def _coerce(f, tp, value):
    """Check and convert one value; raises SettingsError(reason) without the display name."""
    base, optional, elem = _unpack(tp)
    meta = f.metadata
    if value is None:
        if optional or f.default is None:
            return None
        raise SettingsError(f.name, f"must be given (a {_type_name(tp)})")
    if base is tuple:
        items = value if isinstance(value, (list, tuple)) else [value]
        value = tuple(_scalar(f, elem, v) for v in items)
        for v in value:
            _limits(f, v)
        return value
    value = _scalar(f, base, value)
    _limits(f, value)
    if meta.get("choices") and value not in meta["choices"]:
        raise SettingsError(f.name, f"must be one of {', '.join(map(str, meta['choices']))}; got {value!r}")
    return value


def _scalar(f, base, value):
    if base is bool:
        if isinstance(value, bool):
            return value
        raise SettingsError(f.name, f"must be true or false; got {value!r}")
    if base is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise SettingsError(f.name, f"must be an integer; got {value!r}")
        return int(value)
    if base is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SettingsError(f.name, f"must be a number; got {value!r}")
        value = float(value)
        if value != value:
            raise SettingsError(f.name, "must be a number, not NaN")
        return value
    if base is str:
        if not isinstance(value, str):
            raise SettingsError(f.name, f"must be a string; got {value!r}")
        return value
    return value


def _limits(f, v):
    m = f.metadata
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return
    lo, hi = m.get("minimum"), m.get("maximum")
    if lo is not None:
        if m.get("exclusive_minimum") and not v > lo:
            raise SettingsError(f.name, f"must be > {lo:g}; got {v:g}")
        if not m.get("exclusive_minimum") and not v >= lo:
            raise SettingsError(f.name, f"must be >= {lo:g}; got {v:g}")
    if hi is not None and not v <= hi:
        raise SettingsError(f.name, f"must be <= {hi:g}; got {v:g}")


def validate(obj) -> None:
    """Check every field of a settings instance (called by its ``__post_init__``)."""
    hints = _hints(type(obj))
    for f in fields(obj):
        v = _coerce(f, hints[f.name], getattr(obj, f.name))
        object.__setattr__(obj, f.name, v)


# --------------------------------------------------------------------------- building
def _display(style: str, section: str | None, name: str, f=None) -> str:
    if style == "cli":
        return flag(f) if f is not None else "--" + name.replace("_", "-")
    if style == "toml":
        return f"[{section}] {name}" if section else name
    return name


def build(cls, values: dict, *, style: str = "python", section: str | None = None):
    """``cls(**values)`` with unknown keys and bad values reported in ``style``
    (``"python"``, ``"toml"`` with ``section``, or ``"cli"``)."""
    names = {f.name: f for f in fields(cls)}
    for k in values:
        if k not in names:
            close = difflib.get_close_matches(k, list(names), n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else f"; keys are {', '.join(names)}"
            raise InputError(f"{_display(style, section, k)}: unknown option{hint}")
    try:
        return cls(**values)
    except SettingsError as exc:
        raise exc.rename(_display(style, section, exc.field, names.get(exc.field))) from None


def from_mapping(cls, mapping: dict | None, *, section: str | None = None, where: str = ""):
    """Settings from a TOML table; errors read ``where: [section] key: reason``."""
    try:
        return build(cls, dict(mapping or {}), style="toml", section=section)
    except InputError as exc:
        raise InputError(f"{where}: {exc}" if where else str(exc)) from None


def to_dict(obj) -> dict:
    """Plain JSON-able values of a settings instance (tuples as lists)."""
    out = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def settings_key(obj, **extra) -> str:
    """SHA-256 of the settings' values (fields with ``key=False`` left out) and ``extra``,
    serialised with sorted keys: the same settings give the same key in any key order."""
    vals = {f.name: getattr(obj, f.name) for f in fields(obj) if f.metadata.get("key", True)}
    blob = json.dumps({"settings": vals, **extra}, sort_keys=True, default=list)
    return hashlib.sha256(blob.encode()).hexdigest()


def describe(cls, section: str) -> str:
    """The TOML keys of a settings class, one line each: ``key = default  # type: help``."""
    hints = _hints(cls)
    lines = [f"[{section}]"]
    for f in fields(cls):
        d = f.default
        shown = "(none)" if d is None else json.dumps(list(d) if isinstance(d, tuple) else d)
        lines.append(f"  {f.name} = {shown}  # {_type_name(hints[f.name])}: {f.metadata.get('help', '')}")
    return "\n".join(lines)


def parse_override(text: str, option_name: str = "--set") -> tuple[str, str, Any]:
    """``"stage.option=value"`` -> (stage, option, value), the value read as TOML
    (bare words are strings, as ``epitool simulate --set``)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise InputError(f"{option_name} {text!r}: expected STAGE.OPTION=VALUE, e.g. lisa.permutations=99")
    lhs, raw = text.split("=", 1)
    stage, name = lhs.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except Exception:
        value = raw.strip()
    return stage.strip(), name.strip(), value


def settings_dataclass(cls):
    """Decorator: a frozen dataclass whose field values are checked (:func:`validate`) on
    construction, before the class's own ``__post_init__`` checks relations between fields."""
    own = cls.__dict__.get("__post_init__")

    def __post_init__(self):
        validate(self)
        if own is not None:
            own(self)

    cls.__post_init__ = __post_init__
    return dataclass(frozen=True)(cls)
