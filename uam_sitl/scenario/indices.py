"""The performance indices: the paper's Tables 2 and 3 and the ones that separate the laws (one definition).

Used by ``uam-sitl reproduce`` and by the ground station alike, so its input is plain arrays: for each
channel a tuple ``(t_us, actual, shaped, raw)`` of equal-length 1-D arrays (sim time in integer
microseconds; the measured value; the shaped reference the controller tracked; the raw target, which
jumps at the scenario's steps). Channel kinds ("position" in m, "joint" in rad, "angle" in rad, e.g.
yaw) come from ``uam_sitl.scenario.sequence.CHANNELS`` unless given. Optionally, command series on the
same time grid (``commands``: {"thrust": total thrust (N), "tau1", "tau2": joint torques (N m)}) and the
sequence time of a disturbance onset (``disturbance_onset_us``).

Terms. A *step* of a channel is a sample where its raw target changes (and sample 0, if the raw target
differs from the actual value there), of size D = |new target - previous target| (at sample 0:
|target - actual|). An *event* is a step of any channel; the *phases* are the intervals between
consecutive events (and from the first sample, to the end of the data): the scenario's 10 s phases,
phase k holding target k of ``sequence.paper_targets``. A step starts its phase, and its *window* is
that phase: it ends at the next event (any channel's step, which also ends the phase) or the end of
the data. The *band* of a step is +-2 % of D around the new target. The output has *settled* once it
has stayed in the band for ``settle_hold_s`` (default 1 s, as long as the tracking-error transient; the
ideal ISMC's own overshoot peaks 1.07 s after it enters the band, on a top flat to 0.002 % of D) or to
the end of the window; the step's
*own response* runs from the step until that hold is complete, the rest of the window is the channel's
*disturbance part* of the phase, and so is every phase in which the channel has no step of its own.

The paper's six (``INDEX_NAMES``; each the worst case over its steps or phases and channels):
- ``settling_time_2pct`` (s): per step, the time from the step until the actual value enters, and
  then stays within until the end of the window, the band; a step that never settles counts its whole
  window. Every channel of every kind takes part.
- ``overshoot`` (%): per step, the largest excursion of the actual value beyond the new target, in the
  direction of the step, over the step's own response, as a percentage of D (0 if it never passes the
  target). Every channel takes part.
- ``max_position_tracking_error`` (m) / ``max_joint_tracking_error`` (rad): the largest
  |actual - shaped reference| over the position (x, y, z) / joint (q1, q2) channels, excluding for
  each channel the first ``transient_s`` (default 1 s) after each of its own steps. Errors caused by
  the motion of *other* channels (the arm kicked by a vehicle move) are included.
- ``steady_state_position_error`` (m) / ``steady_state_joint_error`` (rad): per phase and channel,
  the mean |actual - raw target| over the last ``steady_window_s`` (default 2 s) of the phase; the
  index is the largest over phases and position / joint channels.

Indices that separate the laws (``EXTRA_INDEX_NAMES``, always computed; worst case over steps or
phases and channels of the kind named):
- ``settling_excess_s`` (s): per step, the time from the step until the output has settled (the
  entry into the band that the hold follows) minus the time the shaped reference itself needs to
  enter and stay in the band, 0 if the output is not later; every channel. With a 2 s minimum-jerk
  shaping the reference's own entry is ~1.73 s, which ``settling_time_2pct`` cannot see past.
- ``disturbance_excursion_position`` (m) / ``disturbance_excursion_joint`` (rad): the largest
  |actual - raw target| over the disturbance parts: what moves an output off its target outside its
  own step response (another channel's motion, an external disturbance, an earlier step's slow tail).
- ``max_abs_bias_position`` (m) / ``max_abs_bias_joint`` (rad): the largest |bias| (below).
- ``rms_position_tracking_error`` (m) / ``rms_joint_tracking_error`` (rad): the largest phase RMS of
  actual - shaped reference.
- ``final_position_error`` (m) / ``final_joint_error`` (rad): the largest |final error| (below).

Present only when their input is given (``OPTIONAL_INDEX_NAMES``):
- ``recovery_time_s`` (s): the largest recovery time (below) over every channel.
- ``rms_thrust`` (N) / ``rms_joint_torque`` (N m): the largest phase RMS of the total thrust / of
  either joint torque (control effort).
- ``thrust_variation_per_s`` (N/s) / ``joint_torque_variation_per_s`` (N m/s): the largest phase total
  variation per second, sum |u[k+1] - u[k]| / (t_last - t_first), of the same commands (chattering:
  a square wave of amplitude A and frequency f gives 4 A f).

Per phase and channel (``phase_indices``, units of the channel: m or rad):
``bias`` = mean (actual - raw target) over the last ``steady_window_s`` of the phase (signed);
``steady_error`` = mean |actual - raw target| over the same window; ``rms_error`` = RMS of
(actual - shaped) over the phase; ``final_error`` = actual - raw target at the phase's last sample
(signed); ``disturbance_excursion`` = max |actual - raw target| over the channel's disturbance part of
the phase (0 if there is none: a step that never settles); where the channel steps at the phase's
start also ``settling_s``, ``settling_excess_s`` (s) and ``overshoot_pct`` (%); in the phase holding
``disturbance_onset_us``, ``recovery_s`` (s): the time from the onset until |actual - shaped| is back
within ``recovery_band`` (default 0.01 m / 0.01 rad, the paper's Table 3 steady-state figures) and
stays there to the end of the phase (0 if it never left; from the onset to the phase's last sample if
it does not come back, then ``recovered`` is False). Per phase and command: ``rms`` and
``variation_per_s`` (units of the command, and per second).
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
EXTRA_INDEX_NAMES = (
    "settling_excess_s",
    "disturbance_excursion_position",
    "disturbance_excursion_joint",
    "max_abs_bias_position",
    "max_abs_bias_joint",
    "rms_position_tracking_error",
    "rms_joint_tracking_error",
    "final_position_error",
    "final_joint_error",
)
OPTIONAL_INDEX_NAMES = (
    "recovery_time_s",
    "rms_thrust",
    "thrust_variation_per_s",
    "rms_joint_torque",
    "joint_torque_variation_per_s",
)
ALL_INDEX_NAMES = INDEX_NAMES + EXTRA_INDEX_NAMES + OPTIONAL_INDEX_NAMES

UNITS = {
    "max_position_tracking_error": "m", "max_joint_tracking_error": "rad",
    "settling_time_2pct": "s", "overshoot": "%",
    "steady_state_position_error": "m", "steady_state_joint_error": "rad",
    "settling_excess_s": "s",
    "disturbance_excursion_position": "m", "disturbance_excursion_joint": "rad",
    "max_abs_bias_position": "m", "max_abs_bias_joint": "rad",
    "rms_position_tracking_error": "m", "rms_joint_tracking_error": "rad",
    "final_position_error": "m", "final_joint_error": "rad",
    "recovery_time_s": "s",
    "rms_thrust": "N", "thrust_variation_per_s": "N/s",
    "rms_joint_torque": "N m", "joint_torque_variation_per_s": "N m/s",
}
# The smallest difference of each unit that means something: 0.1 mm, 0.1 mrad, one sample period
# of the SITL (10 ms, the coarsest source), 0.01 % of a step, 10 mN of thrust, 0.1 mN m of torque.
_UNIT_RESOLUTION = {"m": 1e-4, "rad": 1e-4, "s": 0.01, "%": 0.01, "N": 0.01, "N/s": 0.01,
                    "N m": 1e-4, "N m/s": 1e-4}
RESOLUTION = {name: _UNIT_RESOLUTION[unit] for name, unit in UNITS.items()}

COMMAND_NAMES = ("thrust", "tau1", "tau2")  # total thrust (N), joint torques (N m)
DEFAULT_KINDS = {name: kind for name, _attr, kind in CHANNELS}
RECOVERY_BAND = {"position": 0.01, "joint": 0.01, "angle": 0.01}  # m, rad, rad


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


def _event_times(series: Mapping[str, tuple], tol: float) -> tuple[np.ndarray, int]:
    events = set()
    t_end = None
    for entry in series.values():
        t, actual, _s, raw = _arrays(entry)
        events.update(int(t[i]) for i, _p, _n in _step_indices(actual, raw, tol))
        events.add(int(t[0]))
        t_end = int(t[-1]) if t_end is None else max(t_end, int(t[-1]))
    return np.array(sorted(events), dtype=np.int64), t_end


def phase_bounds(series: Mapping[str, tuple], tol: float = 1e-9) -> list[tuple[int, int]]:
    """The phases as (start_us, end_us) sim-time intervals, end exclusive (the next event, or one
    microsecond past the last sample)."""
    events, t_end = _event_times(series, tol)
    ends = list(events[1:]) + [t_end + 1]
    return [(int(a), int(b)) for a, b in zip(events, ends)]


def _entry_and_stay(inside: np.ndarray) -> tuple[int | None, bool]:
    """Index from which ``inside`` holds to the end (None if it is False at the last sample)."""
    if not inside[-1]:
        return None, False
    outside = np.flatnonzero(~inside)
    return (0 if outside.size == 0 else int(outside[-1]) + 1), True


def _settled_at(t: np.ndarray, inside: np.ndarray, hold_us: int) -> int | None:
    """First index j from which ``inside`` holds for ``hold_us`` (or to the last sample), else None."""
    starts = np.flatnonzero(inside & np.concatenate(([True], ~inside[:-1])))
    for j in starts:
        rest = np.flatnonzero(~inside[j:])
        if rest.size == 0 or t[j + rest[0]] - t[j] >= hold_us:
            return int(j)
    return None


def _step_response(t, actual, shaped, i0, i1, prev, new, band, hold_us) -> dict:
    """The indices of one step over its window [i0, i1) (module docstring)."""
    size = abs(new - prev)
    seg_t, seg_y = t[i0:i1], actual[i0:i1]
    inside = np.abs(seg_y - new) <= band * size
    j, settled = _entry_and_stay(inside)
    settling = (seg_t[-1] - t[i0]) * 1e-6 if j is None else (seg_t[j] - t[i0]) * 1e-6
    jr, _ = _entry_and_stay(np.abs(shaped[i0:i1] - new) <= band * size)
    ref_settling = (seg_t[-1] - t[i0]) * 1e-6 if jr is None else (seg_t[jr] - t[i0]) * 1e-6
    js = _settled_at(seg_t, inside, hold_us)
    if js is None:  # never settles: the whole window is its own response
        own_settling, own_end = (seg_t[-1] - t[i0]) * 1e-6, seg_t.size
    else:
        own_settling = (seg_t[js] - t[i0]) * 1e-6
        own_end = int(np.searchsorted(seg_t, seg_t[js] + hold_us))
    direction = np.sign(new - prev)
    over = max(0.0, float(np.max(direction * (seg_y[:own_end] - new)))) / size * 100.0
    dist = np.abs(seg_y[own_end:] - new)
    return {"t_us": int(t[i0]), "size": size, "settling_s": float(settling), "settled": bool(settled),
            "own_settling_s": float(own_settling), "own_settled": js is not None,
            "ref_settling_s": float(ref_settling),
            "settling_excess_s": max(0.0, float(own_settling - ref_settling)),
            "overshoot_pct": over, "own_end_us": int(t[i0 + own_end]) if i0 + own_end < i1 else None,
            "disturbance_excursion": float(dist.max()) if dist.size else 0.0}


def step_metrics(series: Mapping[str, tuple], band: float = 0.02, settle_hold_s: float = 1.0,
                 tol: float = 1e-9) -> list[dict]:
    """The indices of every step of every channel (definitions in the module docstring).

    Returns dicts: channel, t_us (step time), size (D), settling_s (s, paper), settled (bool: in the band
    at the end of the window), own_settling_s (s), own_settled (bool), ref_settling_s (s),
    settling_excess_s (s), overshoot_pct (%), own_end_us (end of the own response, None if it fills
    the window), disturbance_excursion (channel units: the rest of the window).
    """
    events, t_end = _event_times(series, tol)
    hold_us = round(settle_hold_s * 1e6)
    out = []
    for name, entry in series.items():
        t, actual, shaped, raw = _arrays(entry)
        for i0, prev, new in _step_indices(actual, raw, tol):
            if abs(new - prev) <= tol:
                continue
            later = events[events > t[i0]]
            i1 = int(np.searchsorted(t, later[0])) if later.size else t.size
            out.append({"channel": name, **_step_response(t, actual, shaped, i0, i1, prev, new, band, hold_us)})
    return out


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
    """Per channel, the largest over phases of mean |actual - raw| in the phase's last window."""
    w = round(steady_window_s * 1e6)
    bounds = phase_bounds(series, tol)
    out = {}
    for name, entry in series.items():
        t, actual, _shaped, raw = _arrays(entry)
        worst = 0.0
        for a, b in bounds:
            sel = (t >= max(a, b - w)) & (t < b)
            if sel.any():
                worst = max(worst, float(np.mean(np.abs(actual[sel] - raw[sel]))))
        out[name] = worst
    return out


def _recovery(t, err, onset_us: int, band: float) -> tuple[float, bool]:
    """(s from the onset until ``err`` is within ``band`` and stays, recovered?) over samples t >= onset."""
    sel = t >= onset_us
    tt, ee = t[sel], err[sel]
    if tt.size == 0:
        return 0.0, True
    out = np.flatnonzero(ee > band)
    if out.size == 0:
        return 0.0, True
    if out[-1] == ee.size - 1:
        return (tt[-1] - onset_us) * 1e-6, False
    return (tt[out[-1] + 1] - onset_us) * 1e-6, True


def _command_arrays(commands: Mapping[str, object] | None, n: int) -> dict:
    out = {}
    for name, values in (commands or {}).items():
        if name not in COMMAND_NAMES:
            raise ValueError(f"unknown command {name!r}; known: {', '.join(COMMAND_NAMES)}")
        if values is None:
            continue
        arr = np.asarray(values, dtype=float)
        if arr.shape != (n,):
            raise ValueError(f"command {name!r} needs shape ({n},) on the channels' time grid, got {arr.shape}")
        out[name] = arr
    return out


def phase_indices(series: Mapping[str, tuple], commands: Mapping[str, object] | None = None,
                  disturbance_onset_us: int | None = None, kinds: Mapping[str, str] | None = None,
                  band: float = 0.02, settle_hold_s: float = 1.0, steady_window_s: float = 2.0,
                  recovery_band: Mapping[str, float] | None = None, tol: float = 1e-9) -> dict:
    """{phase k: {channel or command: {index: value}}} (keys and units in the module docstring).

    ``commands``: optional {"thrust" | "tau1" | "tau2": (n,) array} sampled at the channels' t_us
    (the first channel's grid); None entries are skipped. ``disturbance_onset_us``: optional sequence
    time (us) of a disturbance onset; ``recovery_s`` is computed in the phase that holds it.
    ``recovery_band``: {kind: band} (m / rad), default ``RECOVERY_BAND``.
    """
    kinds = _kinds(series, kinds)
    rband = dict(RECOVERY_BAND if recovery_band is None else recovery_band)
    bounds = phase_bounds(series, tol)
    steps = {(s["channel"], s["t_us"]): s for s in step_metrics(series, band, settle_hold_s, tol)}
    w = round(steady_window_s * 1e6)
    out: dict = {k: {} for k in range(len(bounds))}
    for name, entry in series.items():
        t, actual, shaped, raw = _arrays(entry)
        for k, (a, b) in enumerate(bounds):
            sel = (t >= a) & (t < b)
            if not sel.any():
                continue
            e_raw = actual[sel] - raw[sel]
            e_ref = actual[sel] - shaped[sel]
            steady = (t >= max(a, b - w)) & (t < b)
            d = {"bias": float(np.mean(actual[steady] - raw[steady])),
                 "steady_error": float(np.mean(np.abs(actual[steady] - raw[steady]))),
                 "rms_error": float(np.sqrt(np.mean(e_ref ** 2))),
                 "final_error": float(e_raw[-1])}
            step = steps.get((name, int(t[sel][0])))
            if step is not None:
                d.update(settling_s=step["settling_s"], settling_excess_s=step["settling_excess_s"],
                         overshoot_pct=step["overshoot_pct"], disturbance_excursion=step["disturbance_excursion"])
            else:
                d["disturbance_excursion"] = float(np.max(np.abs(e_raw)))
            if disturbance_onset_us is not None and a <= disturbance_onset_us < b:
                rec, ok = _recovery(t[sel], np.abs(e_ref), int(disturbance_onset_us), rband[kinds[name]])
                d.update(recovery_s=rec, recovered=ok)
            out[k][name] = d
    first = next(iter(series.values()))
    t = np.asarray(first[0], dtype=np.int64)
    for name, u in _command_arrays(commands, t.shape[0]).items():
        for k, (a, b) in enumerate(bounds):
            sel = (t >= a) & (t < b)
            if sel.sum() < 2:
                continue
            uu, tt = u[sel], t[sel]
            out[k][name] = {"rms": float(np.sqrt(np.mean(uu ** 2))),
                            "variation_per_s": float(np.sum(np.abs(np.diff(uu))) / ((tt[-1] - tt[0]) * 1e-6))}
    return out


def summary_indices(phases: Mapping[int, Mapping[str, dict]], kinds: Mapping[str, str] | None = None) -> dict:
    """The per-run figures of ``phase_indices`` output: the extra and optional indices except
    ``settling_excess_s`` (module docstring: the worst case over phases and channels of a kind)."""
    kinds = dict(DEFAULT_KINDS if kinds is None else kinds)

    def worst(key: str, kind_or_names, use_abs: bool = True) -> float | None:
        vals = [abs(d[key]) if use_abs else d[key]
                for per in phases.values() for name, d in per.items()
                if (name in kind_or_names if isinstance(kind_or_names, tuple) else kinds.get(name) == kind_or_names)
                and key in d]
        return float(max(vals)) if vals else None

    out = {
        "disturbance_excursion_position": worst("disturbance_excursion", "position") or 0.0,
        "disturbance_excursion_joint": worst("disturbance_excursion", "joint") or 0.0,
        "max_abs_bias_position": worst("bias", "position") or 0.0,
        "max_abs_bias_joint": worst("bias", "joint") or 0.0,
        "rms_position_tracking_error": worst("rms_error", "position") or 0.0,
        "rms_joint_tracking_error": worst("rms_error", "joint") or 0.0,
        "final_position_error": worst("final_error", "position") or 0.0,
        "final_joint_error": worst("final_error", "joint") or 0.0,
    }
    optional = {
        "recovery_time_s": worst("recovery_s", tuple(kinds)),
        "rms_thrust": worst("rms", ("thrust",)),
        "thrust_variation_per_s": worst("variation_per_s", ("thrust",)),
        "rms_joint_torque": worst("rms", ("tau1", "tau2")),
        "joint_torque_variation_per_s": worst("variation_per_s", ("tau1", "tau2")),
    }
    out.update({k: v for k, v in optional.items() if v is not None})
    return out


def _kinds(series: Mapping[str, tuple], kinds: Mapping[str, str] | None) -> dict:
    kinds = dict(DEFAULT_KINDS if kinds is None else kinds)
    missing = [c for c in series if c not in kinds]
    if missing:
        raise ValueError(f"no kind for channel(s) {', '.join(missing)}")
    return kinds


def compute_indices(series: Mapping[str, tuple], kinds: Mapping[str, str] | None = None,
                    transient_s: float = 1.0, steady_window_s: float = 2.0, band: float = 0.02,
                    commands: Mapping[str, object] | None = None, disturbance_onset_us: int | None = None,
                    settle_hold_s: float = 1.0) -> dict:
    """Every per-run index as a float: the six of paper_tables.json (``INDEX_NAMES``), then
    ``EXTRA_INDEX_NAMES``, then those of ``OPTIONAL_INDEX_NAMES`` whose input is given (definitions
    and units in the module docstring).

    ``series``: {channel: (t_us, actual, shaped, raw)}; ``kinds``: {channel: "position"|"joint"|"angle"}
    (default: uam_sitl.scenario.sequence.CHANNELS); ``commands`` and ``disturbance_onset_us``: see
    ``phase_indices``. Raises ValueError on malformed input or an unknown channel.
    """
    kinds = _kinds(series, kinds)
    steps = step_metrics(series, band, settle_hold_s)
    track = tracking_errors(series, transient_s)
    steady = steady_state_errors(series, steady_window_s)
    phases = phase_indices(series, commands, disturbance_onset_us, kinds, band, settle_hold_s, steady_window_s)

    def worst(values: dict, kind: str) -> float:
        vals = [v for c, v in values.items() if kinds[c] == kind]
        return float(max(vals)) if vals else 0.0

    out = {
        "max_position_tracking_error": worst(track, "position"),
        "max_joint_tracking_error": worst(track, "joint"),
        "settling_time_2pct": float(max((s["settling_s"] for s in steps), default=0.0)),
        "overshoot": float(max((s["overshoot_pct"] for s in steps), default=0.0)),
        "steady_state_position_error": worst(steady, "position"),
        "steady_state_joint_error": worst(steady, "joint"),
        "settling_excess_s": float(max((s["settling_excess_s"] for s in steps), default=0.0)),
    }
    out.update(summary_indices(phases, kinds))
    return {name: out[name] for name in ALL_INDEX_NAMES if name in out}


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
