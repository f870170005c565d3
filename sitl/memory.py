"""Memory checks made before a run starts, so that a size that cannot fit is refused with a
message instead of ending in the kernel's out-of-memory kill."""

from __future__ import annotations

MAX_FRACTION = 0.8
"""A run may plan on this fraction of the memory that is free when it starts."""


def available_bytes() -> float | None:
    """MemAvailable of /proc/meminfo, None where there is none (the check is then skipped)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        return None
    return None


def too_large(need_bytes: float, available: float | None = None) -> str | None:
    """None when `need_bytes` fits in MAX_FRACTION of the free memory, else the words for the
    message: 'about X GB of memory, and Y GB are free'."""
    free = available_bytes() if available is None else available
    if free is None or need_bytes <= MAX_FRACTION * free:
        return None
    return f"about {need_bytes / 1e9:.1f} GB of memory, and {free / 1e9:.1f} GB are free"
