"""The navigator: the flight behaviours (hold, takeoff, land, RTL, mission, offboard) and the joint targets."""

from .context import NavContext
from .navigator import Navigator

__all__ = ["NavContext", "Navigator"]
