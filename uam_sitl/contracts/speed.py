"""The ``--speed`` option every command shares: ``1`` (real time), a factor ``F`` or ``max``."""

from __future__ import annotations

import math


def parse_speed(text) -> float:
    """``"1"``, a positive finite factor ``"F"`` or ``"max"`` -> speed factor (``math.inf`` for max).

    Raises ValueError naming the accepted forms for anything else (``inf``, ``nan``, ``0``, ``-2``)."""
    s = str(text).strip().lower()
    if s == "max":
        return math.inf
    try:
        f = float(s)
    except ValueError:
        raise ValueError(f"speed must be a positive number or 'max', got {text!r}") from None
    if not (math.isfinite(f) and f > 0):
        raise ValueError(f"speed must be a positive number or 'max', got {text!r}")
    return f
