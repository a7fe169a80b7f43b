"""What the flight logic reports, in order: operator texts, mode and arming changes, mission news.

The parts of the vehicle (commander, navigator, control step) post into one :class:`EventQueue`; the
MAVLink face drains it and turns the events into STATUSTEXT, MISSION_ITEM_REACHED and MISSION_CURRENT.
Severities are MAVLink's MAV_SEVERITY values. Times are sim time in integer microseconds.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from uam_sitl.contracts.mav import mavlink

log = logging.getLogger(__name__)

# MAV_SEVERITY
SEV_EMERGENCY = mavlink.MAV_SEVERITY_EMERGENCY
SEV_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
SEV_ERROR = mavlink.MAV_SEVERITY_ERROR
SEV_WARNING = mavlink.MAV_SEVERITY_WARNING
SEV_NOTICE = mavlink.MAV_SEVERITY_NOTICE
SEV_INFO = mavlink.MAV_SEVERITY_INFO

STATUSTEXT_LEN = 50  # STATUSTEXT.text holds 50 characters


@dataclass(frozen=True)
class StatusText:
    """An operator message (MAVLink STATUSTEXT): MAV_SEVERITY and at most 50 characters of text."""

    severity: int
    text: str


@dataclass(frozen=True)
class ModeChanged:
    """The flight mode changed at sim time ``time_us`` (mode names as in ``PX4_MODES``)."""

    time_us: int
    old: str
    new: str
    reason: str


@dataclass(frozen=True)
class ArmedChanged:
    """Armed state changed at sim time ``time_us``."""

    time_us: int
    armed: bool
    reason: str


class EventQueue:
    """The vehicle's events since the last :meth:`drain`, in the order they happened.

    The mission store keeps its own list (``MissionStore.events``); :meth:`collect_mission` moves it
    in at the points where the flight logic looks at the mission, so both stay in one order."""

    def __init__(self, mission) -> None:
        self._mission = mission
        self._events: list = []

    def text(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (cut to 50 characters) and log it."""
        text = text[:STATUSTEXT_LEN]
        log.log(logging.WARNING if severity <= SEV_WARNING else logging.INFO, "%s", text)
        self._events.append(StatusText(severity, text))

    def post(self, event) -> None:
        self._events.append(event)

    def collect_mission(self) -> None:
        if self._mission.events:
            self._events.extend(self._mission.events)
            self._mission.events.clear()

    def drain(self) -> list:
        """Events since the last call, in order; mission events are merged in where they happened."""
        self.collect_mission()
        out, self._events = self._events, []
        return out
