"""The ISMC autopilot: control laws (``autopilot.control``, socket-free), the flight logic
(modes, missions, parameters, failsafes) and the MAVLink faces towards the plant and ground stations."""
