"""The batched LM compiled: lm.solve_lm_batch's algorithm on the fused model, one measurement
at a time in a numba loop (`@njit(cache=True)`: compiled once per machine, then loaded from
numba's cache).

Same model as MeasurementModel._fused (lighthouse.geometry.measured_angles with each rotor's
calibration; the tilt term's argument clipped to [-1, 1]), same prior residuals as
Prior.residuals_batch, same damping, steps and stopping rules as solve_lm_batch; the 6x6
system is solved by Gaussian elimination with partial pivoting (what LAPACK's gesv does), so
the two paths agree to rounding wherever the iterations take the same branches and to the
solver's tolerance otherwise (tests/test_lm_kernel.py).  numpy (lm.solve_lm_batch_numpy) stays
the reference.  Why compiled: a body node's fit is a dozen angles, so numpy's cost is the
number of calls, ~100 per LM iteration, not the arithmetic.
"""
from __future__ import annotations

import math

import numpy as np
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


@njit(cache=True)
def _eval(p, R, pd, A, t, cph, ctan, ccurve, cgm, cgp, m, w, up_cone, up_width, pos_mean,
          pos_sigma, n_prior, r, J):
    """Whitened residuals r (M + n_prior,) and Jacobian J (M + n_prior, 6) at (p, R); returns
    the cost 0.5 |r|^2.  M = P K, row i K + k: photodiode i, column k = 2 station + rotor."""
    P = pd.shape[0]
    K = A.shape[0]
    cost = 0.0
    for i in range(P):
        q0 = R[0, 0] * pd[i, 0] + R[0, 1] * pd[i, 1] + R[0, 2] * pd[i, 2]
        q1 = R[1, 0] * pd[i, 0] + R[1, 1] * pd[i, 1] + R[1, 2] * pd[i, 2]
        q2 = R[2, 0] * pd[i, 0] + R[2, 1] * pd[i, 1] + R[2, 2] * pd[i, 2]
        x0, x1, x2 = p[0] + q0, p[1] + q1, p[2] + q2
        for k in range(K):
            row = i * K + k
            wk = w[row]
            if wk == 0.0:
                r[row] = 0.0
                for c6 in range(6):
                    J[row, c6] = 0.0
                continue
            f, gw0, gw1, gw2 = rotor_angle(x0, x1, x2, k, A, t, cph, ctan, ccurve, cgm, cgp)
            e = m[row] - f                                   # wrapped to (-pi, pi]
            e = math.pi - ((math.pi - e) % (2.0 * math.pi))
            r[row] = e * wk
            cost += 0.5 * r[row] * r[row]
            s = -wk
            J[row, 0] = gw0 * s
            J[row, 1] = gw1 * s
            J[row, 2] = gw2 * s
            J[row, 3] = (q1 * gw2 - q2 * gw1) * s            # d / d phi: q x gw
            J[row, 4] = (q2 * gw0 - q0 * gw2) * s
            J[row, 5] = (q0 * gw1 - q1 * gw0) * s
    row = P * K
    if up_cone >= 0.0:                                       # Prior.residuals_batch, upright
        nz = R[2, 2]
        if nz > 1.0:
            nz = 1.0
        elif nz < -1.0:
            nz = -1.0
        excess = math.acos(nz) - up_cone
        for c6 in range(6):
            J[row, c6] = 0.0
        if excess > 0.0:
            r[row] = excess / up_width
            s = max(math.hypot(R[0, 2], R[1, 2]), 1e-12)
            J[row, 3] = -R[1, 2] / s / up_width
            J[row, 4] = R[0, 2] / s / up_width
        else:
            r[row] = 0.0
        cost += 0.5 * r[row] * r[row]
        row += 1
    if pos_sigma > 0.0:                                      # Gaussian position term
        for j in range(3):
            r[row] = (p[j] - pos_mean[j]) / pos_sigma
            for c6 in range(6):
                J[row, c6] = 0.0
            J[row, j] = 1.0 / pos_sigma
            cost += 0.5 * r[row] * r[row]
            row += 1
    return cost


@njit(cache=True)
def predict_with_jacobian_batch(pd, A, t, cph, ctan, ccurve, cgm, cgp, p, R, mask):
    """MeasurementModel.predict_with_jacobian for N poses: (C (N, P, K), J (N, P, K, 6)),
    only where mask (N, P * K) is true (0 elsewhere)."""
    N, P, K = p.shape[0], pd.shape[0], A.shape[0]
    C = np.zeros((N, P, K))
    Jo = np.zeros((N, P, K, 6))
    for n in range(N):
        for i in range(P):
            q0 = R[n, 0, 0] * pd[i, 0] + R[n, 0, 1] * pd[i, 1] + R[n, 0, 2] * pd[i, 2]
            q1 = R[n, 1, 0] * pd[i, 0] + R[n, 1, 1] * pd[i, 1] + R[n, 1, 2] * pd[i, 2]
            q2 = R[n, 2, 0] * pd[i, 0] + R[n, 2, 1] * pd[i, 1] + R[n, 2, 2] * pd[i, 2]
            for k in range(K):
                if not mask[n, i * K + k]:
                    continue
                f, gw0, gw1, gw2 = rotor_angle(p[n, 0] + q0, p[n, 1] + q1, p[n, 2] + q2, k, A,
                                                t, cph, ctan, ccurve, cgm, cgp)
                C[n, i, k] = f
                Jo[n, i, k, 0] = gw0
                Jo[n, i, k, 1] = gw1
                Jo[n, i, k, 2] = gw2
                Jo[n, i, k, 3] = q1 * gw2 - q2 * gw1
                Jo[n, i, k, 4] = q2 * gw0 - q0 * gw2
                Jo[n, i, k, 5] = q0 * gw1 - q1 * gw0
    return C, Jo


@njit(cache=True)
def predict_rows(pd, A, t, cph, ctan, ccurve, cgm, cgp, p, R, i_pd, k):
    """One angle per pose: C(p[m], R[m]) at photodiode i_pd[m], column k[m] (M,)."""
    M = p.shape[0]
    out = np.empty(M)
    for m in range(M):
        i = i_pd[m]
        x0 = p[m, 0] + R[m, 0, 0] * pd[i, 0] + R[m, 0, 1] * pd[i, 1] + R[m, 0, 2] * pd[i, 2]
        x1 = p[m, 1] + R[m, 1, 0] * pd[i, 0] + R[m, 1, 1] * pd[i, 1] + R[m, 1, 2] * pd[i, 2]
        x2 = p[m, 2] + R[m, 2, 0] * pd[i, 0] + R[m, 2, 1] * pd[i, 1] + R[m, 2, 2] * pd[i, 2]
        out[m] = rotor_angle(x0, x1, x2, k[m], A, t, cph, ctan, ccurve, cgm, cgp)[0]
    return out


@njit(cache=True)
def _solve6(A, g, d):
    """d = -A^-1 g for a 6x6 A (copied), Gaussian elimination with partial pivoting."""
    M = A.copy()
    b = -g.copy()
    n = 6
    for col in range(n):
        piv = col
        best = abs(M[col, col])
        for rr in range(col + 1, n):
            if abs(M[rr, col]) > best:
                best, piv = abs(M[rr, col]), rr
        if piv != col:
            for cc in range(n):
                M[col, cc], M[piv, cc] = M[piv, cc], M[col, cc]
            b[col], b[piv] = b[piv], b[col]
        for rr in range(col + 1, n):
            f = M[rr, col] / M[col, col]
            if f != 0.0:
                for cc in range(col, n):
                    M[rr, cc] -= f * M[col, cc]
                b[rr] -= f * b[col]
    for rr in range(n - 1, -1, -1):
        s = b[rr]
        for cc in range(rr + 1, n):
            s -= M[rr, cc] * d[cc]
        d[rr] = s / M[rr, rr]


@njit(cache=True)
def _normal(r, J, H, g):
    n = r.shape[0]
    for a in range(6):
        s = 0.0
        for i in range(n):
            s += J[i, a] * r[i]
        g[a] = s
        for b in range(a, 6):
            s = 0.0
            for i in range(n):
                s += J[i, a] * J[i, b]
            H[a, b] = s
            H[b, a] = s


@njit(cache=True)
def _exp_times(phi, R, out):
    """out = exp([phi]x) R (lm._exp_so3_batch's Rodrigues formula)."""
    x, y, z = phi[0], phi[1], phi[2]
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    E = np.empty((3, 3))
    E[0, 0] = 1.0 - b * (y * y + z * z)
    E[1, 1] = 1.0 - b * (x * x + z * z)
    E[2, 2] = 1.0 - b * (x * x + y * y)
    E[0, 1] = b * x * y - a * z
    E[1, 0] = b * x * y + a * z
    E[0, 2] = b * x * z + a * y
    E[2, 0] = b * x * z - a * y
    E[1, 2] = b * y * z - a * x
    E[2, 1] = b * y * z + a * x
    for i in range(3):
        for j in range(3):
            out[i, j] = E[i, 0] * R[0, j] + E[i, 1] * R[1, j] + E[i, 2] * R[2, j]


@njit(cache=True)
def solve_batch(pd, A, t, cph, ctan, ccurve, cgm, cgp, m, w, up_cone, up_width, pos_mean,
                pos_sigma, p0, R0, max_iter, step_tol, lam0, pred_rtol, cost_rtol, floor_step):
    """solve_lm_batch for N measurements: m, w (N, M) angles and weights (1/sigma, 0 where
    missing), p0 (N, 3), R0 (N, 3, 3).  Returns p, R, cost, iterations, converged, the data rms
    residual in units of 1/w (the angle when w = 1/sigma)."""
    N = p0.shape[0]
    M = m.shape[1]
    n_prior = (1 if up_cone >= 0.0 else 0) + (3 if pos_sigma > 0.0 else 0)
    rows = M + n_prior
    P_out = p0.copy()
    R_out = R0.copy()
    cost_out = np.zeros(N)
    it_out = np.zeros(N, np.int64)
    conv_out = np.zeros(N, np.bool_)
    rms_out = np.zeros(N)
    r = np.empty(rows)
    J = np.empty((rows, 6))
    r2 = np.empty(rows)
    J2 = np.empty((rows, 6))
    H = np.empty((6, 6))
    Ad = np.empty((6, 6))
    g = np.empty(6)
    d = np.empty(6)
    pn = np.empty(3)
    Rn = np.empty((3, 3))
    for n in range(N):
        p = P_out[n]
        R = R_out[n]
        mn, wn = m[n], w[n]
        cost = _eval(p, R, pd, A, t, cph, ctan, ccurve, cgm, cgp, mn, wn, up_cone, up_width,
                     pos_mean, pos_sigma, n_prior, r, J)
        lam = lam0
        conv = False
        iters = 0
        for _ in range(max_iter):
            _normal(r, J, H, g)
            dmax = 0.0
            for a in range(6):
                dmax = max(dmax, H[a, a])
            floor = 1e-12 * max(dmax, 1e-300)
            for a in range(6):
                for b in range(6):
                    Ad[a, b] = H[a, b]
                Ad[a, a] += lam * max(H[a, a], floor)
            _solve6(Ad, g, d)
            pred = 0.0
            for a in range(6):
                hd = 0.0
                for b in range(6):
                    hd += H[a, b] * d[b]
                pred += -g[a] * d[a] - 0.5 * d[a] * hd
            if pred <= pred_rtol * cost:
                conv = True
                break
            for j in range(3):
                pn[j] = p[j] + d[j]
            _exp_times(d[3:], R, Rn)
            cost_new = _eval(pn, Rn, pd, A, t, cph, ctan, ccurve, cgm, cgp, mn, wn, up_cone,
                             up_width, pos_mean, pos_sigma, n_prior, r2, J2)
            iters += 1
            step = 0.0
            for a in range(6):
                step = max(step, abs(d[a]))
            if cost_new <= cost:
                flat_gain = cost - cost_new <= cost_rtol * cost_new
                p[:] = pn
                R[:, :] = Rn
                r, r2 = r2, r
                J, J2 = J2, J
                cost = cost_new
                lam = max(lam * 0.1, 1e-12)
                if step < step_tol or flat_gain:
                    conv = True
                    break
            else:
                lam *= 10.0
                if (step < floor_step and lam <= 10.0) or lam > 1e10:
                    conv = True
                    break
        # orthonormalise: one Newton step of the polar decomposition, R (3 I - R^T R) / 2
        Rc = R.copy()
        for i in range(3):
            for j in range(3):
                s = 0.0
                for l in range(3):
                    rtr = Rc[0, l] * Rc[0, j] + Rc[1, l] * Rc[1, j] + Rc[2, l] * Rc[2, j]
                    s += Rc[i, l] * ((3.0 if l == j else 0.0) - rtr)
                R[i, j] = 0.5 * s
        cost_out[n] = cost
        it_out[n] = iters
        conv_out[n] = conv
        # the data rms at the returned (unorthonormalised) pose: as lm._solve computes it
        s2 = 0.0
        cnt = 0
        for i in range(M):
            if wn[i] != 0.0:
                e = r[i] / wn[i]
                s2 += e * e
                cnt += 1
        rms_out[n] = math.sqrt(s2 / max(cnt, 1))
    return P_out, R_out, cost_out, it_out, conv_out, rms_out


def kernel_args(model):
    """The model's per-rotor constants in the kernel's layout (cached on the model)."""
    c = getattr(model, "_kernel_args", None)
    if c is None:
        c = (np.ascontiguousarray(model.pd, float), np.ascontiguousarray(model._A, float),
             np.ascontiguousarray(np.repeat(model.st_pos, 2, axis=0), float),
             np.ascontiguousarray(model._c_phase, float), np.ascontiguousarray(model._c_tan),
             np.ascontiguousarray(model._c_curve, float),
             np.ascontiguousarray(model._c_gibmag, float),
             np.ascontiguousarray(model._c_gibphase, float))
        model._kernel_args = c
    return c


def prior_args(prior):
    up_cone = -1.0 if prior.upright_cone_deg is None else math.radians(prior.upright_cone_deg)
    up_width = math.radians(prior.upright_width_deg)
    if prior.position_sigma_m is not None:
        mean = np.zeros(3) if prior.position_mean is None else np.asarray(prior.position_mean,
                                                                          float)
        return up_cone, up_width, np.ascontiguousarray(mean, float), float(prior.position_sigma_m)
    return up_cone, up_width, np.zeros(3), 0.0
