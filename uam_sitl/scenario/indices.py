"""The performance indices of the paper's Tables 2 and 3, from sampled time series (one definition).

Used by ``uam-sitl reproduce`` and by the ground station alike, so its input is plain arrays: for each
channel a tuple ``(t_us, actual, shaped, raw)`` of equal-length 1-D arrays (sim time in integer
microseconds; the measured value; the shaped reference the controller tracked; the raw target, which
jumps at the scenario's steps). Channel kinds ("position" in m, "joint" in rad, "angle" in rad, e.g.
yaw) come from ``uam_sitl.scenario.sequence.CHANNELS`` unless given.

Terms. A *step* of a channel is a sample where its raw target changes (and sample 0, if the raw target
differs from the actual value there), of size D = |new target - previous target| (at sample 0:
|target - actual|); the step's *window* runs to the channel's next step or the end of the data. An
*event* is a step of any channel; *segments* are the intervals between consecutive events and the
end of the data (the scenario's 10 s phases).

Definitions (all channels of all kinds take part in settling and overshoot; each index is the worst
case over its steps or segments):
- ``settling_time_2pct`` (s): per step, the time from the step until the actual value enters, and
  then stays within until the end of the window, the band +-2 % of D around the new target; a step
  that never settles counts its whole window. The index is the largest over all steps.
- ``overshoot`` (%): per step, the largest excursion of the actual value beyond the new target, in
  the direction of the step, over the window, as a percentage of D (0 if it never passes the
  target). The index is the largest over all steps.
- ``max_position_tracking_error`` (m) / ``max_joint_tracking_error`` (rad): the largest
  |actual - shaped reference| over the position (x, y, z) / joint (q1, q2) channels, excluding for
  each channel the first ``transient_s`` (default 1 s) after each of its own steps. Errors caused by
  the motion of *other* channels (the arm kicked by a vehicle move) are included.
- ``steady_state_position_error`` (m) / ``steady_state_joint_error`` (rad): per segment and channel,
  the mean |actual - raw target| over the last ``steady_window_s`` (default 2 s) of the segment; the
  index is the largest over segments and position / joint channels.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from uam_sitl.scenario.sequence import CHANNELS

INDEX_NAMES = (
    "max_position_tracking_error",
    "max_joint_tracking_error",
    "settling_time_2pct",
    "overshoot",
    "steady_state_position_error",
    "steady_state_joint_error",
)

DEFAULT_KINDS = {name: kind for name, _attr, kind in CHANNELS}


def _arrays(entry):
    t, actual, shaped, raw = entry
    t = np.asarray(t, dtype=np.int64)
    actual = np.asarray(actual, dtype=float)
    shaped = np.asarray(shaped, dtype=float)
    raw = np.asarray(raw, dtype=float)
    n = t.shape[0]
    if t.ndim != 1 or n < 2 or any(a.shape != (n,) for a in (actual, shaped, raw)):
        raise ValueError("each channel needs 1-D arrays t_us, actual, shaped, raw of one length >= 2")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t_us must be strictly increasing")
    return t, actual, shaped, raw


def _step_indices(actual: np.ndarray, raw: np.ndarray, tol: float) -> list[tuple[int, float, float]]:
    """(sample index, previous target, new target) of each step of one channel."""
    steps = []
    if abs(raw[0] - actual[0]) > tol:
        steps.append((0, float(actual[0]), float(raw[0])))
    for i in np.flatnonzero(np.abs(np.diff(raw)) > tol) + 1:
        steps.append((int(i), float(raw[i - 1]), float(raw[i])))
    return steps


def step_metrics(series: Mapping[str, tuple], band: float = 0.02, tol: float = 1e-9) -> list[dict]:
    """Settling time (s) and overshoot (%) of every step of every channel (definitions above).

    Returns dicts: channel, t_us (step time), size (D), settling_s, settled (bool), overshoot_pct.
    """
    out = []
    for name, entry in series.items():
        t, actual, _shaped, raw = _arrays(entry)
        steps = _step_indices(actual, raw, tol)
        for k, (i0, prev, new) in enumerate(steps):
            i1 = steps[k + 1][0] if k + 1 < len(steps) else len(t)
            size = abs(new - prev)
            if size <= tol:
                continue
            seg_t, seg_y = t[i0:i1], actual[i0:i1]
            outside = np.flatnonzero(np.abs(seg_y - new) > band * size)
            if outside.size == 0:
                settling, settled = 0.0, True
            elif outside[-1] == seg_y.size - 1:
                settling, settled = (seg_t[-1] - t[i0]) * 1e-6, False
            else:
                settling, settled = (seg_t[outside[-1] + 1] - t[i0]) * 1e-6, True
            direction = np.sign(new - prev)
            over = max(0.0, float(np.max(direction * (seg_y - new)))) / size * 100.0
            out.append({"channel": name, "t_us": int(t[i0]), "size": size, "settling_s": float(settling),
                        "settled": bool(settled), "overshoot_pct": over})
    return out


def _event_times(series: Mapping[str, tuple], tol: float) -> tuple[np.ndarray, int]:
    events = set()
    t_end = None
    for entry in series.values():
        t, actual, _s, raw = _arrays(entry)
        events.update(int(t[i]) for i, _p, _n in _step_indices(actual, raw, tol))
        events.add(int(t[0]))
        t_end = int(t[-1]) if t_end is None else max(t_end, int(t[-1]))
    return np.array(sorted(events), dtype=np.int64), t_end


def tracking_errors(series: Mapping[str, tuple], transient_s: float = 1.0, tol: float = 1e-9) -> dict:
    """Per channel, max |actual - shaped| outside the first ``transient_s`` after its own steps."""
    out = {}
    for name, entry in series.items():
        t, actual, shaped, raw = _arrays(entry)
        keep = np.ones(t.shape[0], dtype=bool)
        for i0, _p, _n in _step_indices(actual, raw, tol):
            keep &= ~((t >= t[i0]) & (t < t[i0] + round(transient_s * 1e6)))
        err = np.abs(actual - shaped)[keep]
        out[name] = float(err.max()) if err.size else 0.0
    return out


def steady_state_errors(series: Mapping[str, tuple], steady_window_s: float = 2.0, tol: float = 1e-9) -> dict:
    """Per channel, the largest over segments of mean |actual - raw| in the segment's last window."""
    events, t_end = _event_times(series, tol)
    bounds = list(events) + [t_end + 1]
    w = round(steady_window_s * 1e6)
    out = {}
    for name, entry in series.items():
        t, actual, _shaped, raw = _arrays(entry)
        worst = 0.0
        for a, b in zip(bounds[:-1], bounds[1:]):
            sel = (t >= max(a, b - w)) & (t < b)
            if sel.any():
                worst = max(worst, float(np.mean(np.abs(actual[sel] - raw[sel]))))
        out[name] = worst
    return out


def compute_indices(series: Mapping[str, tuple], kinds: Mapping[str, str] | None = None,
                    transient_s: float = 1.0, steady_window_s: float = 2.0, band: float = 0.02) -> dict:
    """The six indices of paper_tables.json (definitions in the module docstring), as floats.

    ``series``: {channel: (t_us, actual, shaped, raw)}; ``kinds``: {channel: "position"|"joint"|"angle"}
    (default: uam_sitl.scenario.sequence.CHANNELS). Raises ValueError on malformed input or an unknown channel.
    """
    kinds = dict(DEFAULT_KINDS if kinds is None else kinds)
    missing = [c for c in series if c not in kinds]
    if missing:
        raise ValueError(f"no kind for channel(s) {', '.join(missing)}")
    steps = step_metrics(series, band)
    track = tracking_errors(series, transient_s)
    steady = steady_state_errors(series, steady_window_s)

    def worst(values: dict, kind: str) -> float:
        vals = [v for c, v in values.items() if kinds[c] == kind]
        return float(max(vals)) if vals else 0.0

    return {
        "max_position_tracking_error": worst(track, "position"),
        "max_joint_tracking_error": worst(track, "joint"),
        "settling_time_2pct": float(max((s["settling_s"] for s in steps), default=0.0)),
        "overshoot": float(max((s["overshoot_pct"] for s in steps), default=0.0)),
        "steady_state_position_error": worst(steady, "position"),
        "steady_state_joint_error": worst(steady, "joint"),
    }


def excursion_during(series: Mapping[str, tuple], channels, moving, tol: float = 1e-9) -> float:
    """Largest |actual - shaped| of ``channels`` (e.g. the joints) inside the windows of the steps of
    the ``moving`` channels (e.g. x, y, z), each window running from the step to the next event (any
    channel's step): how far the arm is thrown while the vehicle moves."""
    events, t_end = _event_times(series, tol)
    windows = []
    for name in moving:
        t, actual, _s, raw = _arrays(series[name])
        for i0, _p, _n in _step_indices(actual, raw, tol):
            later = events[events > t[i0]]
            windows.append((int(t[i0]), int(later[0]) if later.size else t_end + 1))
    worst = 0.0
    for name in channels:
        t, actual, shaped, _raw = _arrays(series[name])
        for a, b in windows:
            sel = (t >= a) & (t < b)
            if sel.any():
                worst = max(worst, float(np.max(np.abs(actual[sel] - shaped[sel]))))
    return worst
