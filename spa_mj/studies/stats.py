"""Statistics of a study: per-metric summaries, tail risk (CVaR), failure and divergence rates.

``spa-mj sweep`` writes :func:`study_stats` of its rows under ``"stats"`` in
``summary.json`` (docs/results.md, definitions in docs/studies.md#statistics).

Definitions, for the ``n`` finite values ``x_(1) <= ... <= x_(n)`` of one
metric over the points whose status is ``"ok"``:

* ``mean``, ``median``, ``max`` as usual;
* ``p95``: the 95th percentile with linear interpolation between order
  statistics (``numpy.percentile``'s default method);
* ``cvar95``: the conditional value at risk at 95 %, the mean of the worst
  5 % of the values, where *worst* is *largest* (every metric here is an error
  or a cost). The tail holds ``k = max(1, ceil(n (1 - alpha)))`` values, the
  ``k`` largest: 20 values give the single largest, 40 values the mean of the
  two largest, 30 values (1.5) the mean of the two largest.

Only ``ok`` points enter these summaries. A lost-track, diverged,
unresolved or failed point has no metric values there (its numbers, where it
has any, describe a run that did not track, or one whose numerics could not
be trusted); it counts in its status's rate, a fraction of all points of the
study. ``divergence_rate`` (lost_track and diverged: the controller lost the
loop) and ``failure_rate`` (the run raised) never count an ``unresolved``
point: the numerics are not blamed on the controller.
"""

from __future__ import annotations

import json
import math

import numpy as np

from spa_mj.run.outputs import STATUSES

__all__ = ["cvar", "tail_size", "metric_stats", "study_stats", "value_label", "STAT_KEYS"]

STAT_KEYS = ("n", "mean", "median", "p95", "max", "cvar95")
"""The keys of one metric's summary (:func:`metric_stats`)."""


def tail_size(n: int, alpha: float = 0.95) -> int:
    """Number of values in the worst ``1 - alpha`` of ``n``: ``max(1, ceil(n (1 - alpha)))``.

    The product is rounded to 9 decimals before the ceiling, so that a tail of
    exactly an integer (20 values at 95 %: 1) is not pushed up by the binary
    rounding of ``1 - 0.95`` (0.05000000000000004).
    """
    if n < 1:
        raise ValueError(f"tail_size needs n >= 1, got {n}")
    return max(1, math.ceil(round(n * (1.0 - alpha), 9)))


def _finite(values) -> np.ndarray:
    out = []
    for v in values:
        if v is None or isinstance(v, bool):
            continue
        try:
            f = float(v)
        except (TypeError, ValueError):
            continue
        if math.isfinite(f):
            out.append(f)
    return np.asarray(out, dtype=float)


def cvar(values, alpha: float = 0.95) -> float | None:
    """The mean of the worst (largest) ``1 - alpha`` of ``values`` (at least one value).

    Parameters
    ----------
    values : iterable of float
        None and non-finite entries are left out.
    alpha : float
        Confidence level, 0 < alpha < 1 (0.95: the worst 5 %).

    Returns
    -------
    float or None
        The mean of the :func:`tail_size` largest finite values; None when
        there is none.
    """
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"cvar alpha must be in (0, 1), got {alpha!r}")
    x = _finite(values)
    if x.size == 0:
        return None
    k = tail_size(x.size, alpha)
    return float(np.mean(np.sort(x)[-k:]))


def metric_stats(values) -> dict:
    """``{"n", "mean", "median", "p95", "max", "cvar95"}`` of the finite ``values``
    (``n = 0`` and None elsewhere when there are none)."""
    x = _finite(values)
    if x.size == 0:
        return {"n": 0, **dict.fromkeys(STAT_KEYS[1:])}
    return {"n": int(x.size), "mean": float(np.mean(x)), "median": float(np.median(x)),
            "p95": float(np.percentile(x, 95.0)), "max": float(np.max(x)), "cvar95": cvar(x, 0.95)}


def value_label(v) -> str:
    """A point key's value as a JSON object key: its JSON text (``0.002``, ``"sine"``,
    ``{"kind": "lqr"}``)."""
    return json.dumps(v, sort_keys=True, allow_nan=True)


_COUNTS = ("points", *STATUSES, *(f"{s}_rate" for s in STATUSES), "failure_rate", "divergence_rate", "marginals")


def _summary(rows: list[dict], metrics) -> dict:
    n = len(rows)
    counts = {s: sum(r.get("status") == s for r in rows) for s in STATUSES}
    ok = [r for r in rows if r.get("status") == "ok"]
    rate = (lambda k: k / n) if n else (lambda k: None)
    return {"points": n, **counts, **{f"{s}_rate": rate(counts[s]) for s in STATUSES},
            "failure_rate": rate(counts["failed"]), "divergence_rate": rate(counts["diverged"] + counts["lost_track"]),
            **{m: metric_stats(r.get(m) for r in ok) for m in metrics}}


def study_stats(rows: list[dict], metrics, keys=None) -> dict:
    """The statistics of a study's summary rows.

    Parameters
    ----------
    rows : list of dict
        One row per point, each with ``status`` (one of
        :data:`spa_mj.run.outputs.STATUSES`) and the metric columns.
    metrics : sequence of str
        The metric columns to summarise.
    keys : sequence of str, optional
        The grid's keys: for each, the same statistics per value of the key
        (the marginal over the other keys).

    Returns
    -------
    dict
        ``{metric: {n, mean, median, p95, max, cvar95}, ..., "points"}``, the
        count of points of each status (``"ok"``, ``"lost_track"``,
        ``"diverged"``, ``"unresolved"``, ``"failed"``), ``"<status>_rate"``
        for each (fractions of all points: they add up to 1),
        ``"failure_rate"`` (= ``failed_rate``) and ``"divergence_rate"`` (the
        controller lost: ``lost_track`` and ``diverged``; an unresolved point
        counts in neither), plus ``"marginals": {key:
        {value_label: {...the same for the points with that value...}}}`` when
        ``keys`` is given (values in order of first appearance, labelled by
        :func:`value_label`), so ``marginals[key][value][metric]["mean"]``.
    """
    metrics = tuple(metrics)
    clash = [m for m in metrics if m in _COUNTS]
    if clash:
        raise ValueError(f"metric name {clash[0]!r} is reserved for a count")
    out = _summary(rows, metrics)
    if keys:
        marg: dict = {}
        for key in keys:
            groups: dict[str, list] = {}
            for r in rows:
                if key in r:
                    groups.setdefault(value_label(r[key]), []).append(r)
            marg[key] = {label: _summary(g, metrics) for label, g in groups.items()}
        out["marginals"] = marg
    return out
