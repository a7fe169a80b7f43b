"""The commander (PX4's Commander): modes, arming, prearm checks, failsafes and link-loss handling.

* :mod:`.rules`: pure decisions (PX4 mode encoding, prearm checks, NAV_DLL_ACT, offboard stream,
  the land detector);
* :mod:`.commander`: :class:`Commander`, the mode state machine, arming and the per-step mode logic;
* :mod:`.request_handler`: :class:`RequestHandler`, the answers to the typed requests of
  ``autopilot.requests``;
* :mod:`.links`: :class:`LinkState` and :class:`LinkFailsafes` (GCS, arm controller, plant links).

The flight behaviours the commander starts are the navigator's (``autopilot.navigator``).
"""

from ..events import SEV_CRITICAL, SEV_INFO, SEV_WARNING, ArmedChanged, ModeChanged, StatusText
from .commander import Commander
from .links import ARM_SETTLE_US, LinkFailsafes, LinkState
from .request_handler import RequestHandler
from .rules import (DLL_HOLD, DLL_LAND, DLL_NONE, DLL_RTL, HOLD_MODES, LANDED_IN_AIR, LANDED_LANDING,
                    LANDED_ON_GROUND, LANDED_TAKEOFF, LANDED_UNDEFINED, MODE_CUSTOM, LandDetector,
                    dll_failsafe_mode, mode_from_custom, mode_from_parts, offboard_stream_ok, prearm_failures)

__all__ = ["ARM_SETTLE_US", "ArmedChanged", "Commander", "DLL_HOLD", "DLL_LAND", "DLL_NONE", "DLL_RTL",
           "HOLD_MODES", "LANDED_IN_AIR", "LANDED_LANDING", "LANDED_ON_GROUND", "LANDED_TAKEOFF",
           "LANDED_UNDEFINED", "LandDetector", "LinkFailsafes", "LinkState", "MODE_CUSTOM", "ModeChanged",
           "RequestHandler", "SEV_CRITICAL", "SEV_INFO", "SEV_WARNING", "StatusText", "dll_failsafe_mode",
           "mode_from_custom", "mode_from_parts", "offboard_stream_ok", "prearm_failures"]
