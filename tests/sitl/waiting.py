"""Waiting in tests for something another process does."""

from __future__ import annotations

import time


def wait_for(cond, timeout_s: float, what: str, poll_s: float = 0.1):
    """cond()'s first truthy value, polled every poll_s; AssertionError naming `what` after
    timeout_s."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        v = cond()
        if v:
            return v
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
