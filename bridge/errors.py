"""What a run of `python -m bridge` fails with: `BridgeError`, and the process's exit statuses.

bridge/session.py raises it, bridge/vehicle_limits.py too (a published limit that cannot be
flown, a stall airspeed unknown when engaging), and bridge/cli.py turns it into the exit status.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_FAILED = 1
"""A run that failed: a vehicle that did not answer within wait_s, a link that failed (a refused
mode change, a setpoint stream that could not start), a release that could not be confirmed."""
EXIT_INPUT = 2
"""Input refused before anything ran: a bad command line, a connection that cannot be opened."""
EXIT_ENGAGE_REFUSED = 3
"""--engage refused by a safety check on what the vehicles report, before anything was sent: the
law cannot run on them (too few aircraft in the estimate, a deployment that does not span 3D, no
ascent direction), or a vehicle whose stall airspeed is unknown."""


class BridgeError(RuntimeError):
    """A vehicle that cannot be opened, does not answer, or refuses; names it (connection string
    and system id) and what went wrong. `summary` holds the run's summary once it is known."""

    def __init__(
        self,
        message: str,
        url: str | None = None,
        sysid: int | None = None,
        *,
        exit_code: int = EXIT_FAILED,
    ) -> None:
        super().__init__(message)
        self.url = url
        self.sysid = sysid
        self.exit_code = exit_code  # the process's exit status (EXIT_*)
        self.summary: dict | None = None
