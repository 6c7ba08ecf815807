import io

from epitool.progress import Progress


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_log_lines_not_carriage_returns(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr("epitool.progress.time.monotonic", clock)
    out = io.StringIO()           # not a TTY
    p = Progress("lisa", stream=out, log_every=10.0)
    for i in range(1, 101):
        clock.t = i * 0.5         # 50 s in all
        p(i, 100)
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    # one line at the first call, then at most one per 10 s, and the last one
    assert 5 <= len(lines) <= 7 and lines[-1] == "lisa: 100/100 (50 s, done)"
    # the ETA of a steady run is the remaining fraction of the elapsed time
    assert lines[1] == "lisa: 21/100 (10 s, ETA 40 s)"   # 10.5 s x 0.79 / 0.21


def test_tty_bar_redraws_in_place(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr("epitool.progress.time.monotonic", clock)
    out = io.StringIO()
    p = Progress("simulate", stream=out, tty=True, every=0.5)
    for i in range(1, 11):
        clock.t = i * 1.0
        p(i, 10, "steps")
    text = out.getvalue()
    assert text.count("\r") == 10 and text.endswith("\n") and text.count("\n") == 1
    assert "[##############################] 10/10 steps" in text
