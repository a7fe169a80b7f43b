"""The statistics of a campaign: ``summary.json`` from the results table.

Per controller and index: the median and the 10th / 90th percentiles over the flights that ended
``ok``. Paired, for each other controller X against the baseline ISMC (``ismc_vs_X``), over the
pairs of flights of the same sample and sweep value that both ended ok, per index (every index is
"lower is better"):
- ``wins``: pairs where ISMC's value is strictly lower; ``n``: pairs;
- ``median_ratio``: the median of ISMC / X over the pairs with X > 0 (< 1: ISMC lower), and
  ``ci95`` its 95 % bootstrap confidence interval (``scipy.stats.bootstrap``, percentile method,
  ``N_RESAMPLES`` resamples from a generator seeded with the campaign's seed);
- ``p_value``: the two-sided Wilcoxon signed-rank test of the paired differences
  (``scipy.stats.wilcoxon``; 1.0 when every difference is 0).
A value that cannot be computed (no pair, one ratio for an interval) is null.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import stats as sps

from uam_sitl.scenario import indices

BASELINE = "ismc"
N_RESAMPLES = 2000


def _num(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def distribution(values) -> dict:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return {"median": None, "p10": None, "p90": None}
    return {"median": _num(np.median(v)), "p10": _num(np.percentile(v, 10)), "p90": _num(np.percentile(v, 90))}


def paired(base, other, seed: int = 0) -> dict:
    """The paired statistics (module docstring) of two equal-length arrays of one index; pairs with
    a non-finite member are left out."""
    a, b = np.asarray(base, dtype=float), np.asarray(other, dtype=float)
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    out = {"wins": int(np.sum(a < b)), "n": int(len(a)), "median_ratio": None, "ci95": None, "p_value": None}
    if len(a) == 0:
        return out
    pos = b > 0
    ratios = a[pos] / b[pos]
    if len(ratios):
        out["median_ratio"] = _num(np.median(ratios))
    if len(ratios) >= 2:
        if np.all(ratios == ratios[0]):
            out["ci95"] = [_num(ratios[0]), _num(ratios[0])]
        else:
            res = sps.bootstrap((ratios,), np.median, confidence_level=0.95, n_resamples=N_RESAMPLES,
                                method="percentile", vectorized=True, random_state=np.random.default_rng(seed))
            out["ci95"] = [_num(res.confidence_interval.low), _num(res.confidence_interval.high)]
    d = a - b
    if np.all(d == 0):
        out["p_value"] = 1.0
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # scipy's notes on ties and small samples
            out["p_value"] = _num(sps.wilcoxon(a, b).pvalue)
    return out


def _block(rows: list[dict], controllers, index_names, seed: int) -> dict:
    dist = {c: {name: distribution([r[name] for r in rows if r["controller"] == c]) for name in index_names}
            for c in controllers}
    pairs = {}
    if BASELINE in controllers:
        base = {(r["sample"], r["sweep_index"]): r for r in rows if r["controller"] == BASELINE}
        for other in controllers:
            if other == BASELINE:
                continue
            mine = {(r["sample"], r["sweep_index"]): r for r in rows if r["controller"] == other}
            keys = sorted(set(base) & set(mine))
            pairs[f"{BASELINE}_vs_{other}"] = {
                name: paired([base[k][name] for k in keys], [mine[k][name] for k in keys], seed)
                for name in index_names}
    return {"indices": dist, "paired": pairs}


def summary(table, samples: int, seed: int, controllers, sweep=None) -> dict:
    """``summary.json`` (module docstring; the schema of docs/CONTROL.md, "Campaigns"). With a
    sweep, ``indices`` and ``paired`` pool every sweep value and ``by_sweep`` has them per value."""
    controllers = list(controllers)
    rows = table.to_pylist()
    ok = [r for r in rows if r["status"] == "ok"]
    names = [n for n in indices.ALL_INDEX_NAMES if any(math.isfinite(r[n]) for r in ok)] or list(indices.INDEX_NAMES)
    doc = {"samples": int(samples), "seed": int(seed), "controllers": controllers}
    doc.update(_block(ok, controllers, names, seed))
    doc["not_ok"] = {c: {"diverged": sum(1 for r in rows if r["controller"] == c and r["status"] == "diverged"),
                         "failed": sum(1 for r in rows if r["controller"] == c and r["status"] == "failed")}
                     for c in controllers}
    if sweep is not None and sweep.param:
        doc["sweep"] = {"param": sweep.param, "values": list(sweep.values)}
        doc["by_sweep"] = {f"{sweep.param}={v:g}": _block([r for r in ok if r["sweep_index"] == i], controllers,
                                                          names, seed)
                           for i, v in enumerate(sweep.values)}
    return doc


def format_summary(doc: dict, names=None) -> str:
    """A plain-text table: per index the median of each controller, then ISMC's paired median ratio
    to each other controller with its wins / n and p-value."""
    ctrls = doc["controllers"]
    if names is None:
        names = list(doc["indices"][ctrls[0]]) if ctrls else []
    pairs = list(doc["paired"])
    head = f"{'index':32s}" + "".join(f"{c:>13s}" for c in ctrls)
    head += "".join(f"{'ISMC/' + p.removeprefix('ismc_vs_'):>30s}" for p in pairs)
    lines = [head]
    for name in names:
        cells = [f"{name:32s}"]
        for c in ctrls:
            m = doc["indices"][c][name]["median"]
            cells.append(f"{'-' if m is None else format(m, '.4g'):>13s}")
        for p in pairs:
            st = doc["paired"][p][name]
            ratio = "-" if st["median_ratio"] is None else format(st["median_ratio"], ".3g")
            pv = "-" if st["p_value"] is None else format(st["p_value"], ".2g")
            cells.append(f"{ratio + ' (' + str(st['wins']) + '/' + str(st['n']) + ', p ' + pv + ')':>30s}")
        lines.append("".join(cells))
    return "\n".join(lines)
