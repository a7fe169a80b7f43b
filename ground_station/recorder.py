"""Telemetry -> time series: what the ground station records of one flight.

The recorder is a listener of :class:`ground_station.link.VehicleLink`: it sees every message of the
vehicle in arrival order and keeps, by the vehicle's sim time (``time_boot_ms``), the streams the
indices and the plots need:

- LOCAL_POSITION_NED: x, y, z (NED, m) and vx, vy, vz (m/s)
- ATTITUDE: roll, pitch, yaw (NED/FRD, rad)
- POSITION_TARGET_LOCAL_NED: the raw target in force, x/y/z (NED, m) and yaw (rad)
- NAMED_VALUE_FLOAT ``q1``, ``q2``, ``q1_sp``, ``q2_sp``: joint angles and their shaped references (rad)
- MISSION_CURRENT: seq and mission_state

:meth:`Recorder.series` aligns them on the LOCAL_POSITION_NED time grid of the sequence window and adds
the raw scenario targets (``*_tgt``) and the shaped references (``*_ref``): the joints' as the
autopilot reports them (``q1_sp``, ``q2_sp``), the vehicle's (x, y, z, yaw) recomputed with the
autopilot's own shaper (``uam_sitl.control.shaping.Shaper``, minimum jerk over ``UAM_SHAPE_T``),
from rest at the first sample, with the targets switching at the scenario's times.
:func:`find_sequence_start` places the sequence start exactly from the observed raw targets. Samples are stored by sim time, so a message that repeats a time replaces
the earlier one (counted in ``counters['duplicate']``); a missing sample is counted in
``counters['gaps']`` and the last value before it is used.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from uam_sitl.contracts.mav import mavlink
from uam_sitl.control.shaping import min_jerk
from uam_sitl.scenario.sequence import DURATION_US, paper_targets, target_at

# Column order of the series and of the CSV. Units: t_s sim seconds since the sequence started;
# positions NED metres; angles radians (attitude NED/FRD, joints as the model defines them).
MEASURED = ("x", "y", "z", "roll", "pitch", "yaw", "q1", "q2")
REFERENCE = ("x_ref", "y_ref", "z_ref", "yaw_ref", "q1_ref", "q2_ref")
TARGET = ("x_tgt", "y_tgt", "z_tgt", "yaw_tgt", "q1_tgt", "q2_tgt")
OBSERVED_TARGET = ("x_pt", "y_pt", "z_pt", "yaw_pt")  # POSITION_TARGET_LOCAL_NED as received
COLUMNS = ("t_us", "t_s") + MEASURED + REFERENCE + TARGET + OBSERVED_TARGET
TARGET_MATCH_TOL = 1e-4  # m / rad: a float32 POSITION_TARGET equals a scenario target within this

log = logging.getLogger("gcs.recorder")

JOINT_NAMES = {"q1": "q1", "q2": "q2", "q1_sp": "q1_ref", "q2_sp": "q2_ref"}


def _name(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


class Recorder:
    """Collects the recorded streams of one vehicle; constructor does no I/O. ``message_ids``: the
    messages it takes (``VehicleLink.decoding_only``)."""

    message_ids = frozenset((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                             mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                             mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, mavlink.MAVLINK_MSG_ID_MISSION_CURRENT))

    def __init__(self) -> None:
        self.position: dict[int, tuple] = {}  # time_us -> (x, y, z, vx, vy, vz)
        self.attitude: dict[int, tuple] = {}  # time_us -> (roll, pitch, yaw)
        self.target: dict[int, tuple] = {}  # time_us -> (x, y, z, yaw) shaped reference
        self.joints: dict[str, dict[int, float]] = {k: {} for k in JOINT_NAMES.values()}
        self.mission_current: tuple[int, int] | None = None  # (seq, mission_state), latest
        self.latest_time_us: int | None = None
        self.recording = False
        self.counters = {"messages": 0, "duplicate": 0, "gaps": 0, "nonfinite": 0}

    def _put(self, table: dict, time_us: int, value) -> None:
        if time_us in table:
            self.counters["duplicate"] += 1
        table[time_us] = value
        if self.latest_time_us is None or time_us > self.latest_time_us:
            self.latest_time_us = time_us

    def __call__(self, msg) -> None:
        """Listener entry point: one received MAVLink message."""
        kind = msg.get_type()
        if kind == "MISSION_CURRENT":
            self.mission_current = (msg.seq, getattr(msg, "mission_state", 0))
            return
        if not self.recording:
            if hasattr(msg, "time_boot_ms") and kind in ("LOCAL_POSITION_NED", "ATTITUDE"):
                t = int(msg.time_boot_ms) * 1000
                if self.latest_time_us is None or t > self.latest_time_us:
                    self.latest_time_us = t
            return
        self.counters["messages"] += 1
        if kind == "NAMED_VALUE_FLOAT":  # four of the recorded messages of a step
            name = msg.name  # pymavlink's text, already cut at its first NUL
            column = JOINT_NAMES.get(name if type(name) is str and "\x00" not in name else _name(name))
            if column is not None:
                if not math.isfinite(msg.value):
                    self.counters["nonfinite"] += 1
                    if self.counters["nonfinite"] == 1:
                        log.warning("non-finite %s = %r at sim t = %d ms (kept as NaN; counted)", column,
                                    msg.value, msg.time_boot_ms)
                self._put(self.joints[column], msg.time_boot_ms * 1000, msg.value)
        elif kind == "LOCAL_POSITION_NED":
            self._put(self.position, msg.time_boot_ms * 1000, (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
        elif kind == "ATTITUDE":
            self._put(self.attitude, msg.time_boot_ms * 1000, (msg.roll, msg.pitch, msg.yaw))
        elif kind == "POSITION_TARGET_LOCAL_NED":
            self._put(self.target, msg.time_boot_ms * 1000, (msg.x, msg.y, msg.z, msg.yaw))

    def mission_complete(self) -> bool:
        return self.mission_current is not None and self.mission_current[1] == mavlink.MISSION_STATE_COMPLETE

    def series(self, t0_us: int, shaping_s: float = 0.0, duration_us: int = DURATION_US,
               targets=None) -> dict[str, np.ndarray]:
        """The recorded flight on the position time grid of [t0, t0 + duration], as arrays (COLUMNS).

        ``t_us`` is sim time since the sequence started (int64 us), ``t_s`` the same in seconds.
        Other streams are sampled at the same sim time (the last value at or before it).
        ``shaping_s``: the autopilot's minimum-jerk time (parameter UAM_SHAPE_T) for ``*_ref``."""
        targets = targets or paper_targets()
        times = sorted(t for t in self.position if t0_us <= t <= t0_us + duration_us)
        if not times:
            raise ValueError(f"no LOCAL_POSITION_NED recorded in the sequence window from t0 = {t0_us} us")
        lookups = {
            "attitude": (self.attitude, (math.nan,) * 3),
            "target": (self.target, (math.nan,) * 4),
            **{k: (self.joints[k], math.nan) for k in self.joints},
        }
        sorted_keys = {k: sorted(tab) for k, (tab, _) in lookups.items()}
        cursors = {k: -1 for k in lookups}
        out = {c: [] for c in COLUMNS}
        gaps = 0
        for t in times:
            row = {}
            for key, (table, empty) in lookups.items():
                keys = sorted_keys[key]
                i = cursors[key]
                while i + 1 < len(keys) and keys[i + 1] <= t:
                    i += 1
                cursors[key] = i
                if i < 0:
                    row[key] = empty
                    gaps += 1
                else:
                    if keys[i] != t:
                        gaps += 1
                    row[key] = table[keys[i]]
            x, y, z = self.position[t][:3]
            roll, pitch, yaw = row["attitude"]
            xr, yr, zr, yawr = row["target"]
            seq_t = t - t0_us
            tgt = target_at(seq_t, targets)
            values = {
                "t_us": seq_t, "t_s": seq_t / 1e6, "x": x, "y": y, "z": z,
                "roll": roll, "pitch": pitch, "yaw": yaw, "q1": row["q1"], "q2": row["q2"],
                "x_pt": xr, "y_pt": yr, "z_pt": zr, "yaw_pt": yawr,
                "x_ref": math.nan, "y_ref": math.nan, "z_ref": math.nan, "yaw_ref": math.nan,
                "q1_ref": row["q1_ref"], "q2_ref": row["q2_ref"],
                "x_tgt": tgt.x, "y_tgt": tgt.y, "z_tgt": tgt.z, "yaw_tgt": tgt.yaw,
                "q1_tgt": tgt.q1, "q2_tgt": tgt.q2,
            }
            for c in COLUMNS:
                out[c].append(values[c])
        self.counters["gaps"] = gaps
        arrays = {c: np.asarray(v, dtype=np.int64 if c == "t_us" else float) for c, v in out.items()}
        for name in ("x", "y", "z", "yaw"):
            arrays[f"{name}_ref"] = shaped_reference(arrays["t_us"], arrays[f"{name}_tgt"], float(arrays[name][0]),
                                                     shaping_s)
        return arrays

    def find_sequence_start(self, estimate_us: int, step_us: int, targets=None,
                            search_us: int = 1_000_000) -> int | None:
        """The exact sim time of the sequence start, from the observed raw targets.

        The mission switches targets at exact sim times (NAV_DELAY runs on sim time), so the first
        POSITION_TARGET_LOCAL_NED showing the scenario's second target, minus that target's time, is
        the start. Only a switch within ``search_us`` of where ``estimate_us`` puts it counts, and
        only if the sample ``step_us`` before it was received (so no sample was lost); else None."""
        targets = targets or paper_targets()
        if len(targets) < 2:
            return None
        second = targets[1]
        want = (second.x, second.y, second.z, second.yaw)
        expected = estimate_us + second.time_us
        times = sorted(t for t in self.target if abs(t - expected) <= search_us)
        for i, t in enumerate(times):
            if all(abs(a - b) <= TARGET_MATCH_TOL for a, b in zip(self.target[t], want)):
                if i == 0 or t - times[i - 1] > step_us:
                    return None
                return t - second.time_us
        return None


def shaped_reference(t_us: np.ndarray, raw: np.ndarray, initial: float, shaping_s: float) -> np.ndarray:
    """The shaped reference of one channel, as the autopilot's ``Shaper`` makes it: ``raw`` (sampled at
    ``t_us``) with a minimum-jerk transition of ``shaping_s`` seconds at each sample where it changes,
    starting at rest at ``initial`` (pure function).

    Transitions that start at rest (the previous one finished: the paper's steps are 10 s apart) are
    the rest-to-rest ``uam_sitl.control.shaping.min_jerk``, evaluated here for all samples at once;
    only a target that changes during a running transition needs the ``Shaper`` itself (compiled
    code, about 60 MB more memory in this process), which is then used for the whole channel."""
    t_us = np.asarray(t_us, dtype=np.int64)
    raw = np.asarray(raw, dtype=float)
    changes = [0] + [i for i in range(1, len(raw)) if raw[i] != raw[i - 1]]
    starts = [int(t_us[i]) for i in changes]
    if shaping_s > 0 and any(b - a < round(shaping_s * 1e6) for a, b in zip(starts, starts[1:])):
        return _shaped_by_shaper(t_us, raw, initial, shaping_s)
    out = np.empty(len(raw))
    level = float(initial)
    bounds = changes + [len(raw)]
    for k, (i0, i1) in enumerate(zip(bounds[:-1], bounds[1:])):
        target = float(raw[i0])
        tau = (t_us[i0:i1] - t_us[i0]) * 1e-6
        out[i0:i1] = [min_jerk(level, target, shaping_s, float(x))[0] for x in tau]
        level = target
    return out


def _shaped_by_shaper(t_us: np.ndarray, raw: np.ndarray, initial: float, shaping_s: float) -> np.ndarray:
    from uam_sitl.control.shaping import Shaper

    shaper = Shaper(1, shaping_s, [initial])
    out = np.empty(len(t_us))
    last = None
    for i, (t, r) in enumerate(zip(t_us, raw)):
        if r != last:
            shaper.set_target(int(t), [r])
            last = r
        out[i] = shaper.sample(int(t))[0][0]
    return out
