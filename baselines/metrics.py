"""Metrics of a sampled signal that ``pour paper`` and ``pour tune`` (its objective) both report, defined once.

The objective's compiled kernels track the samples online and call :func:`band_crossing_fraction` at the end;
:func:`settling_time` reads the same quantity off a recorded signal. The outflow interruptions are the
evaluation's (``pour_env.evaluation.outflow_interruptions``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SETTLING_BAND = 0.02
"""Default settling band, a fraction of the target (2 %)."""


@njit(cache=True)
def band_crossing_fraction(d_out: float, d_in: float, band_abs: float) -> float:
    """Where, between two samples one period apart, a signal enters the band for good: the fraction in [0, 1]
    of the period from the last sample outside the band (distance ``d_out`` from the target) to the next
    (``d_in``), by linear interpolation of the distance to the band's edge ``band_abs`` (same unit as y)."""
    if d_out > d_in:
        return min(max((d_out - band_abs) / (d_out - d_in), 0.0), 1.0)
    return 1.0


def settling_time(t, y, target: float, band: float = SETTLING_BAND) -> float:
    """Settling time [s]: the time after which abs(y - target) <= band * abs(target) up to the end of ``t``.

    The band's crossing is interpolated linearly between the last sample outside it and the next (so the
    objective's cost varies continuously with the gains, not in steps of the sampling period); ``t[0]`` if
    no sample is outside, inf if the last one is.
    """
    t, y = np.asarray(t, dtype=np.float64), np.asarray(y, dtype=np.float64)
    d = np.abs(y - target)
    band_abs = band * abs(target)
    outside = np.flatnonzero(d > band_abs)
    if len(outside) == 0:
        return float(t[0])
    k = outside[-1]
    if k == len(t) - 1:
        return math.inf
    return float(t[k] + band_crossing_fraction(d[k], d[k + 1], band_abs) * (t[k + 1] - t[k]))
