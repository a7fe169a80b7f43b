"""The ground station: ``uam-gcs paper`` flies the paper's Section 4 through MAVLink (pymavlink).

Modules: ``link`` (a small MAVLink client: heartbeat, health, parameters, commands with ACK and
retries, mission upload, .tlog), ``recorder`` (telemetry -> time series by sim time), ``paper`` (the
mission and the flight), ``report`` (indices via ``uam_sitl.scenario.indices``, JSON, CSV, table), ``plots``
(Figures 5-11), ``config`` (``[gcs]`` TOML section), ``main`` (the command line).
"""
