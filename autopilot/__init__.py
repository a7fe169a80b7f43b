"""The ISMC autopilot: control laws (``uam_sitl.control``, socket-free), the flight logic
(modes, missions, parameters, failsafes) and the MAVLink faces towards the plant and ground stations."""
