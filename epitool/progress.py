"""Progress of long runs: a bar with ETA on a terminal, plain lines in a log.

On a TTY the line is redrawn in place (``\\r``) at most every ``every`` seconds; when the
stream is not a terminal (a log file, CI, a pipe) one plain line is written at most every
``log_every`` seconds and at the end, so logs do not fill with carriage returns.
"""

from __future__ import annotations

import sys
import time


class Progress:
    """``p(done, total, note="")`` reports ``done`` of ``total`` units of ``label``."""

    def __init__(self, label: str, stream=None, every: float = 0.5, log_every: float = 10.0,
                 tty: bool | None = None):
        # sys.stderr looked up at run time, not import time (redirections, pytest capture)
        self.stream = stream or sys.stderr
        self.label = label
        self.tty = self.stream.isatty() if tty is None else tty
        self.every = every if self.tty else log_every
        self.t0 = time.monotonic()
        self.last = -float("inf")
        self.finished = False

    def __call__(self, done: int, total: int, note: str = "") -> None:
        now = time.monotonic()
        end = total > 0 and done >= total
        if (now - self.last < self.every and not end) or self.finished:
            return
        self.last = now
        elapsed = now - self.t0
        frac = done / total if total else 1.0
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        tail = f" {note}" if note else ""
        if self.tty:
            bar = "#" * int(30 * frac)
            self.stream.write(f"\r{self.label} [{bar:<30}] {done}/{total}{tail}  "
                              f"{elapsed:5.1f} s, ETA {eta:5.1f} s ")
            if end:
                self.stream.write("\n")
        else:
            state = "done" if end else f"ETA {eta:.0f} s"
            self.stream.write(f"{self.label}: {done}/{total}{tail} ({elapsed:.0f} s, {state})\n")
        self.stream.flush()
        self.finished = end
