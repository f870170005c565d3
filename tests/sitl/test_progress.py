"""The progress bar on a terminal: what the run logs while it is drawn goes through it, on a line
of its own, and logging gets its handlers back when it closes."""

from __future__ import annotations

import io
import logging
import sys

from sitl.wiring import progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_warning_during_the_flight_does_not_break_into_the_bar(monkeypatch):
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    root = logging.getLogger()
    handler = logging.StreamHandler(term)  # as sitl.swarm's logging.basicConfig makes it
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    before = list(root.handlers)
    root.addHandler(handler)
    try:
        bar = progress(10.0, quiet=False)
        assert bar is not None
        bar.update(3)
        logging.getLogger("bridge.link").warning("system 3 (udpin:127.0.0.1:14542): taken over")
        bar.update(2)
        bar.close()
        bar.close()  # once is enough; a second close does nothing
        assert handler in root.handlers  # given back
    finally:
        root.removeHandler(handler)
    assert root.handlers == before
    text = term.getvalue()
    line = "WARNING bridge.link: system 3 (udpin:127.0.0.1:14542): taken over\n"
    assert line in text
    # the bar was cleared off its line before the warning, and drawn again after it
    before_line, after_line = text.split(line)
    assert "0/10" in before_line and before_line.endswith("\r")
    assert after_line.startswith("\r") and "/10" in after_line
    assert "5/10" in after_line


def test_no_bar_without_a_terminal_or_when_quiet(monkeypatch):
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert progress(10.0, quiet=False) is None
    monkeypatch.setattr(sys, "stderr", _Terminal())
    assert progress(10.0, quiet=True) is None
