"""The fused model's rotor angle compiled with numba, for the per-sweep filter's one-row
updates (estimator/sweep_row.py imports rotor_angle from here).

Same formula as MeasurementModel._fused (lighthouse.geometry.measured_angles with each rotor's
calibration; the tilt term's argument clipped to [-1, 1]) and as rotor_angle in
estimator/lm_core.c (the batched LM's C kernel).  tests/test_tracking.py holds the row equal
to MeasurementModel.
"""
from __future__ import annotations

import math

from numba import njit


@njit(cache=True, inline="always")
def rotor_angle(x0, x1, x2, k, A, t, cph, ctan, ccurve, cgm, cgp):
    """MeasurementModel._fused for one world point and rotor column k: the angle f and its
    gradient in the world (gw0, gw1, gw2)."""
    d0, d1, d2 = x0 - t[k, 0], x1 - t[k, 1], x2 - t[k, 2]
    a = A[k, 0, 0] * d0 + A[k, 0, 1] * d1 + A[k, 0, 2] * d2
    b = A[k, 1, 0] * d0 + A[k, 1, 1] * d1 + A[k, 1, 2] * d2
    c = A[k, 2, 0] * d0 + A[k, 2, 1] * d1 + A[k, 2, 2] * d2
    ax = math.atan2(b, a)
    ay = math.atan2(c, a)
    iab = 1.0 / (a * a + b * b)
    iac = 1.0 / (a * a + c * c)
    inv_r = math.sqrt(iab)
    ut = c * inv_r * ctan[k]
    if ut > 1.0:
        ut = 1.0
    elif ut < -1.0:
        ut = -1.0
    tilt = math.asin(ut)
    phase_g = ax + cgp[k]
    f = (ax - tilt) + cgm[k] * math.sin(phase_g) - (cph[k] + ccurve[k] * ay * ay)
    one_m = 1.0 - ut * ut
    dasin = 1.0 / math.sqrt(one_m) if one_m > 0.0 else 0.0
    k1 = (1.0 + cgm[k] * math.cos(phase_g)) * iab
    k2 = -2.0 * ccurve[k] * ay * iac
    k3 = dasin * ctan[k] * inv_r
    k4 = k3 * c * iab
    g0 = k4 * a - k1 * b - k2 * c
    g1 = k1 * a + k4 * b
    g2 = k2 * a - k3
    gw0 = g0 * A[k, 0, 0] + g1 * A[k, 1, 0] + g2 * A[k, 2, 0]
    gw1 = g0 * A[k, 0, 1] + g1 * A[k, 1, 1] + g2 * A[k, 2, 1]
    gw2 = g0 * A[k, 0, 2] + g1 * A[k, 1, 2] + g2 * A[k, 2, 2]
    return f, gw0, gw1, gw2
