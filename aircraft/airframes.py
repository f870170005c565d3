"""The airframe catalogue under the aircraft room's name: it lives in controllers.airframes.

The catalogue is data and arithmetic (no JSBSim), in controllers/ so that `python -m bridge`
reads it without importing the aircraft room; this module only names it here.
"""

from controllers.airframes import (
    AIRFRAMES_TOML,
    DEFAULT_AIRFRAME,
    REFERENCE_AIRFRAME,
    Airframe,
    AirframeDataError,
    UnknownAirframeError,
    airframe_names,
    load_airframe,
)

__all__ = [
    "AIRFRAMES_TOML",
    "DEFAULT_AIRFRAME",
    "REFERENCE_AIRFRAME",
    "Airframe",
    "AirframeDataError",
    "UnknownAirframeError",
    "airframe_names",
    "load_airframe",
]
