"""Exceptions and warnings raised by epitool.

Bad input is reported once, at the boundary, with an :class:`InputError` that names the
file, frame or label concerned and says what to do. The command line turns it into a
single line on stderr and exit status 2.

Options named in messages. A message that tells the user to set an option names it with
:func:`opt` (``f"pass {opt('z_project', 'max', 'mean')}"``), not spelt out in one front
end's syntax. The error keeps the reference, and each front end renders it its own way
(:meth:`InputError.render`):

=========  ===========================  ==============================================
style      ``opt('kind', 'images')``    used by
=========  ===========================  ==============================================
python     ``kind='images'``            ``str(exc)``: the library, notebooks
cli        ``--kind images``            ``epitool <command>`` (flags of the settings)
set        ``--set lisa.value=images``  stage options inside ``epitool analyze``
=========  ===========================  ==============================================

``opt('axes')`` names the option alone (``axes`` / ``--axes``); ``opt('axes', '')`` asks for
a value (``axes=`` / ``--axes``). A wrapped error keeps its references:
:meth:`InputError.in_stage` prefixes ``[stage]`` (``epitool analyze``) and
:meth:`InputError.prefixed` any text.
"""

from __future__ import annotations

import re

__all__ = ["InputError", "EpitoolWarning", "opt"]

_MARK = "\x00"
_REF = re.compile("\x00([A-Za-z_][A-Za-z0-9_]*)(?:=([^\x00]*))?\x00")


def opt(name: str, *values) -> str:
    """A reference to option ``name`` (a settings field) for an :class:`InputError` message.

    ``values`` are the values to suggest (several: alternatives, rendered "a or b"); ``''``
    asks for a value without suggesting one. Values are written as on the command line
    (``'max'``, ``'TZYX'``, ``True``).
    """
    if not values:
        return f"{_MARK}{name}{_MARK}"
    return f"{_MARK}{name}={'|'.join(str(v) for v in values)}{_MARK}"


def _python_value(v: str) -> str:
    if v in ("True", "False", "None"):
        return v
    if "=" in v:      # NAME=VALUE on the command line is a mapping in Python
        key, _, val = v.partition("=")
        return "{" + repr(key) + ": " + repr(val) + "}"
    try:
        float(v)
        return v
    except ValueError:
        return repr(v)


def _default_flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _render_ref(name: str, values, style: str, section: str | None, flag_of) -> str:
    vals = None if values is None else ([] if values == "" else values.split("|"))
    if style == "python":
        if vals is None:
            return name
        return f"{name}=" + " or ".join(_python_value(v) for v in vals)
    if style == "set" and section:
        if vals is None:
            return f"[{section}] {name}"
        vals = [v.lower() if v in ("True", "False") else v for v in vals]   # TOML booleans
        return " or ".join(f"--set {section}.{name}={v}" for v in vals) if vals else \
            f"--set {section}.{name}=..."
    flag = flag_of(name) if flag_of is not None else _default_flag(name)
    if vals is None or not vals:
        return flag
    if vals in (["True"], ["true"]):
        return flag
    if vals in (["False"], ["false"]):
        return "--no-" + flag[2:]
    return f"{flag} " + " or ".join(vals)


def _render(template, style, stage, flag_of, input_style=None, input_options=(),
            section_of=None) -> str:
    """``section_of(name)``, if given, names the section of each option (None: a flag);
    otherwise every option is ``stage``'s."""
    def sub(m):
        name, values = m.group(1), m.group(2)
        st = input_style if (input_style and name in input_options) else style
        if st == "set" and stage and values is None and m.start() == 0:
            # the message begins with the option it is about ("min_area: must be >= 0"):
            # after the "[stage] " prefix the bare name is the TOML key of that table
            return name
        sec = section_of(name) if section_of is not None else stage
        if st == "set" and sec is None:
            st = input_style or "cli"
        return _render_ref(name, values, st, sec, flag_of)

    text = _REF.sub(sub, template)
    return f"[{stage}] {text}" if stage else text


class InputError(ValueError):
    """Input that epitool cannot analyse correctly.

    The message names the offending file, frame or cell and what the user can do; options
    in it are references made with :func:`opt` (see the module docstring), so ``str(exc)``
    reads ``kind='images'`` and the command line ``--kind images``.

    Attributes
    ----------
    template : str
        The message with its option references.
    stage : str or None
        The ``epitool analyze`` stage the error happened in (:meth:`in_stage`).
    """

    def __init__(self, message: str = "", *, stage: str | None = None):
        message = str(message)
        self.template = message
        self.stage = stage
        super().__init__(self.render("python"))

    @property
    def options(self) -> tuple[str, ...]:
        """Names of the options the message refers to."""
        return tuple(m.group(1) for m in _REF.finditer(self.template))

    def render(self, style: str = "python", flag_of=None, input_style: str | None = None,
               input_options=()) -> str:
        """The message with option references in ``style`` (``"python"``, ``"cli"``, ``"set"``).

        ``flag_of(name)`` gives the command-line flag of an option (default ``--`` + the
        name with dashes). With ``style="set"`` the references use the error's
        :attr:`stage`; options listed in ``input_options`` are rendered in ``input_style``
        instead (``epitool analyze`` takes its input options as flags).
        """
        return _render(self.template, style, self.stage, flag_of, input_style, input_options)

    def in_stage(self, stage: str) -> "InputError":
        """This error as raised inside ``stage`` of ``epitool analyze`` (``[stage] ...``)."""
        new = InputError(self.template, stage=stage)
        new.__dict__.update({k: v for k, v in self.__dict__.items() if k not in ("template", "stage")})
        return new

    def prefixed(self, prefix: str) -> "InputError":
        """The same error with ``prefix`` before its message (option references kept)."""
        return InputError(prefix + self.template, stage=self.stage)


class EpitoolWarning(UserWarning):
    """A result is valid but deserves attention (e.g. an empty frame, a constant signal).

    Like :class:`InputError`, its message may name options with :func:`opt`: ``str()``
    reads them the Python way, :meth:`render` the way of a front end.
    """

    def __init__(self, message="", *args):
        self.template = str(message)
        super().__init__(_render(self.template, "python", None, None), *args)

    def render(self, style: str = "python", flag_of=None) -> str:
        """The message with option references in ``style`` (see :meth:`InputError.render`)."""
        return _render(self.template, style, None, flag_of)
