"""ctypes binding of the batched LM in C (estimator/lm_core.c, built as estimator/_lmcore*.so).

The compiled path of estimator/lm.py: solve_batch, predict_with_jacobian_batch and
predict_rows take a MeasurementModel and numpy arrays and cross into C once per batch; and of
estimator/consistency.py: consistency_batch; of estimator/intracycle.py: angle_shifts; of
estimator/initial.py: triangulation_starts and p3p_starts.  The numpy paths (lm.solve_lm_batch_numpy,
MeasurementModel.predict_with_jacobian, consistency.consistency_numpy,
intracycle.angle_shifts_numpy, initial.triangulation_starts_numpy,
initial.p3p_starts_numpy) are the references they are
tested equal to (tests/test_lm_core.py, tests/test_consistency_core.py,
tests/test_intracycle.py, tests/test_triangulation_core.py, tests/test_p3p_core.py).  Loading
costs a dlopen (~1 ms), nothing to compile.  The struct mirrors are checked against the C
sizeof at load, so a layout change in lm_core.h not mirrored here fails loudly.

load() raises LibraryMissing (an ImportError) when the library is not built.
"""
from __future__ import annotations

import ctypes as ct
import math
import weakref
from pathlib import Path

import numpy as np

from lighthouse.native import LibraryMissing, find_library  # noqa: F401 (LibraryMissing: re-exported)

_VERSION = 7            # LM_CORE_VERSION of lm_core.h
_ERRORS = {-1: "out of memory", -2: "photodiode or rotor column index out of range",
           -3: "empty model or bad size"}


class _Model(ct.Structure):
    _fields_ = [("n_pd", ct.c_int64), ("n_col", ct.c_int64)] + \
        [(f, ct.c_void_p) for f in ("pd", "A", "centre", "phase", "tan_tilt", "curve",
                                    "gibmag", "gibphase")]


class _Prior(ct.Structure):
    _fields_ = [("up_cone", ct.c_double), ("up_width", ct.c_double),
                ("pos_mean", ct.c_double * 3), ("pos_sigma", ct.c_double)]


class _Options(ct.Structure):
    _fields_ = [("max_iter", ct.c_int64), ("step_tol", ct.c_double), ("lam0", ct.c_double),
                ("pred_rtol", ct.c_double), ("cost_rtol", ct.c_double),
                ("floor_step", ct.c_double), ("gn_lambda", ct.c_double)]


class _Errors(ct.Structure):
    _fields_ = [("angle_var", ct.c_double), ("station_pos_sd", ct.c_void_p),
                ("station_rot_sd", ct.c_void_p), ("pd_pos_sd", ct.c_double),
                ("rotor_offset_sd", ct.c_void_p)]


def _find_library() -> Path:
    return find_library(Path(__file__).parent, "_lmcore", "the batched LM library")


_LIB = None


def load():
    """The library, opened and checked once (LibraryMissing if not built, ImportError if its
    layout differs from the mirrors here)."""
    global _LIB
    if _LIB is not None:
        return _LIB
    path = _find_library()
    lib = ct.CDLL(str(path))
    lib.lm_sizeof.restype = ct.c_size_t
    lib.lm_sizeof.argtypes = [ct.c_uint]
    sizes = {"lm_model_t": (lib.lm_sizeof(0), ct.sizeof(_Model)),
             "lm_prior_t": (lib.lm_sizeof(1), ct.sizeof(_Prior)),
             "lm_options_t": (lib.lm_sizeof(2), ct.sizeof(_Options)),
             "lm_errors_t": (lib.lm_sizeof(4), ct.sizeof(_Errors))}
    for name, (c_size, mirror) in sizes.items():
        if c_size != mirror:
            raise LibraryMissing(f"{path}: {name} is {c_size} bytes in C, {mirror} in the binding "
                                 "(a stale build): "
                                 "rebuild with `pip install -e .` or update estimator/lm_core.py")
    if lib.lm_sizeof(3) != _VERSION:
        raise LibraryMissing(f"{path}: LM_CORE_VERSION {lib.lm_sizeof(3)}, binding {_VERSION} "
                             "(a stale build): rebuild with `pip install -e .`")
    vp, i64 = ct.c_void_p, ct.c_int64
    sigs = {
        "lm_solve_batch": [ct.POINTER(_Model), ct.POINTER(_Prior), ct.POINTER(_Options), i64,
                           vp, vp, vp, vp, vp, vp, vp, vp, vp, vp],
        "lm_data_normal_batch": [ct.POINTER(_Model), i64, vp, vp, vp, vp, vp, vp, vp],
        "lm_scaled_singular_values": [i64, vp, vp, vp],
        "lm_consistency_from_normal": [i64, vp, ct.c_double, vp, vp, ct.c_double, vp, vp, vp],
        "lm_plausible_batch": [ct.POINTER(_Model), i64, vp, vp, vp, vp, ct.c_double, vp],
        "lm_predict_with_jacobian_batch": [ct.POINTER(_Model), i64, vp, vp, vp, vp, vp],
        "lm_predict_rows": [ct.POINTER(_Model), i64, vp, vp, vp, vp, vp],
        "lm_angle_shifts": [ct.POINTER(_Model), i64, vp, vp, vp, vp, i64, vp, vp, vp, vp, vp],
        "lm_triangulation_starts": [ct.POINTER(_Model), i64, vp, ct.c_int, ct.c_double,
                                    ct.c_double, vp, vp, vp],
        "lm_p3p_starts": [ct.POINTER(_Model), i64, vp, i64, vp, ct.c_double, ct.c_double, i64,
                          vp, vp, vp, vp],
        "lm_consistency_batch": [ct.POINTER(_Model), ct.POINTER(_Errors), i64, vp, vp, vp, vp,
                                 vp, vp, vp],
    }
    for name, args in sigs.items():
        f = getattr(lib, name)
        f.restype = ct.c_int
        f.argtypes = args
    _LIB = lib
    return lib


def _check(rc: int, what: str) -> None:
    if rc == -1:
        raise MemoryError(f"{what}: {_ERRORS[rc]}")
    if rc == -2:
        raise IndexError(f"{what}: {_ERRORS[rc]}")
    if rc != 0:
        raise ValueError(f"{what}: {_ERRORS.get(rc, f'error {rc}')}")


def _f64(a, shape=None) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    return a if shape is None else a.reshape(shape)


# model -> its lm_model_t, kept beside the model rather than on it: a struct of pointers
# cannot be pickled, and models travel to Dask workers
_MODELS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def model_args(model) -> _Model:
    """The model's per-rotor constants as an lm_model_t (cached per model, with the arrays it
    points into)."""
    c = _MODELS.get(model)
    if c is None:
        arrays = (_f64(model.pd), _f64(model._A), _f64(np.repeat(model.st_pos, 2, axis=0)),
                  _f64(model._c_phase), _f64(model._c_tan), _f64(model._c_curve),
                  _f64(model._c_gibmag), _f64(model._c_gibphase))
        c = _Model(model.n_pd, 2 * model.n_st, *(a.ctypes.data for a in arrays))
        c._keep = arrays                     # the struct points into these
        _MODELS[model] = c
    return c


def prior_args(prior) -> _Prior:
    up_cone = -1.0 if prior.upright_cone_deg is None else math.radians(prior.upright_cone_deg)
    up_width = math.radians(prior.upright_width_deg)
    if prior.position_sigma_m is not None:
        mean = (0.0, 0.0, 0.0) if prior.position_mean is None else \
            tuple(float(v) for v in prior.position_mean)
        return _Prior(up_cone, up_width, (ct.c_double * 3)(*mean), float(prior.position_sigma_m))
    return _Prior(up_cone, up_width, (ct.c_double * 3)(0.0, 0.0, 0.0), 0.0)


def solve_batch(model, prior, m, w, p0, R0, max_iter, step_tol, lam0, pred_rtol, cost_rtol,
                floor_step, gn_lambda, with_normal: bool = False):
    """lm.solve_lm_batch for N measurements: m, w (N, M) angles and weights (1/sigma, 0 where
    missing), p0 (N, 3), R0 (N, 3, 3).  Returns p, R, cost, iterations, converged, the data rms
    residual in units of 1/w (the angle when w = 1/sigma); with_normal, also the data rows'
    cost (N,) and normal matrix (N, 6, 6) at the solution (data_normal_batch's)."""
    lib = load()
    n = len(p0)
    M = model.n_pd * 2 * model.n_st
    m = _f64(m, (n, M))
    w = _f64(w, (n, M))
    p = np.array(p0, dtype=np.float64, order="C").reshape(n, 3)
    R = np.array(R0, dtype=np.float64, order="C").reshape(n, 3, 3)
    cost, rms = np.empty(n), np.empty(n)
    iters = np.empty(n, np.int64)
    conv = np.empty(n, np.uint8)
    d_cost, d_H = (np.empty(n), np.empty((n, 6, 6))) if with_normal else (None, None)
    opt = _Options(int(max_iter), float(step_tol), float(lam0), float(pred_rtol),
                   float(cost_rtol), float(floor_step), float(gn_lambda))
    _check(lib.lm_solve_batch(model_args(model), prior_args(prior), opt, n, m.ctypes.data,
                              w.ctypes.data, p.ctypes.data, R.ctypes.data, cost.ctypes.data,
                              iters.ctypes.data, conv.ctypes.data, rms.ctypes.data,
                              None if d_cost is None else d_cost.ctypes.data,
                              None if d_H is None else d_H.ctypes.data),
           "lm_solve_batch")
    out = (p, R, cost, iters, conv.view(bool), rms)
    return out + (d_cost, d_H) if with_normal else out


def data_normal_batch(model, m, w, position, rotation):
    """lm.data_normal_batch at N poses: m, w (N, M) as solve_batch.  Returns (cost (N,), rms
    (N,), H (N, 6, 6)) of the whitened data rows."""
    lib = load()
    n = len(position)
    M = model.n_pd * 2 * model.n_st
    m, w = _f64(m, (n, M)), _f64(w, (n, M))
    p, R = _f64(position, (n, 3)), _f64(rotation, (n, 3, 3))
    cost, rms, H = np.empty(n), np.empty(n), np.empty((n, 6, 6))
    _check(lib.lm_data_normal_batch(model_args(model), n, m.ctypes.data, w.ctypes.data,
                                    p.ctypes.data, R.ctypes.data, cost.ctypes.data,
                                    rms.ctypes.data, H.ctypes.data), "lm_data_normal_batch")
    return cost, rms, H


def consistency_from_normal(H, scale, prior_hessian, n_present, angle_var, rotation_sd=False):
    """consistency.consistency_from_normal in C: (expected (N,), cov (N, 6, 6)[, rot_sd (N,)
    rad])."""
    lib = load()
    n = len(H)
    h = _f64(H, (n, 6, 6))
    ph = None if prior_hessian is None else _f64(prior_hessian, (n, 6, 6))
    cnt = np.ascontiguousarray(n_present, np.int64).reshape(n)
    expected, cov = np.empty(n), np.empty((n, 6, 6))
    rot = np.empty(n) if rotation_sd else None
    _check(lib.lm_consistency_from_normal(n, h.ctypes.data, float(scale),
                                          None if ph is None else ph.ctypes.data,
                                          cnt.ctypes.data, float(angle_var),
                                          expected.ctypes.data, cov.ctypes.data,
                                          None if rot is None else rot.ctypes.data),
           "lm_consistency_from_normal")
    return (expected, cov, rot) if rotation_sd else (expected, cov)


def scaled_singular_values(H, scale):
    """api.scaled_singular_values_batch's eigenvalue step: (N, 6) descending."""
    lib = load()
    n = len(H)
    h = _f64(H, (n, 6, 6))
    d = _f64(scale, (6,))
    sv = np.empty((n, 6))
    _check(lib.lm_scaled_singular_values(n, h.ctypes.data, d.ctypes.data, sv.ctypes.data),
           "lm_scaled_singular_values")
    return sv


def plausible_batch(model, position, rotation, seen, max_range):
    """batch.plausible_batch for N poses: seen (N, P, S) bool.  Returns (N,) bool."""
    lib = load()
    n = len(position)
    p, R = _f64(position, (n, 3)), _f64(rotation, (n, 3, 3))
    sn = np.ascontiguousarray(seen, np.uint8).reshape(n, model.n_pd, model.n_st)
    normals = _f64(model.node.normals, (model.n_pd, 3))
    out = np.empty(n, np.uint8)
    _check(lib.lm_plausible_batch(model_args(model), n, p.ctypes.data, R.ctypes.data,
                                  sn.ctypes.data, normals.ctypes.data, float(max_range),
                                  out.ctypes.data), "lm_plausible_batch")
    return out.view(bool)


def predict_with_jacobian_batch(model, position, rotation, mask):
    """MeasurementModel.predict_with_jacobian for N poses: (C (N, P, S, 2), J (N, P, S, 2, 6)),
    only where mask (N, P S 2, or any shape of N P S 2 elements) is true (0 elsewhere)."""
    lib = load()
    n = len(position)
    shape = (n, model.n_pd, model.n_st, 2)
    p = _f64(position, (n, 3))
    R = _f64(rotation, (n, 3, 3))
    mk = np.ascontiguousarray(np.asarray(mask, bool).reshape(shape))
    C = np.empty(shape)
    J = np.empty(shape + (6,))
    _check(lib.lm_predict_with_jacobian_batch(model_args(model), n, p.ctypes.data,
                                              R.ctypes.data, mk.ctypes.data, C.ctypes.data,
                                              J.ctypes.data), "lm_predict_with_jacobian_batch")
    return C, J


def predict_rows(model, position, rotation, i_pd, column):
    """One angle per pose: C(position[m], rotation[m]) at photodiode i_pd[m], rotor column
    column[m] = 2 station + rotor (M,).  IndexError on an index out of range."""
    lib = load()
    n = len(position)
    p = _f64(position, (n, 3))
    R = _f64(rotation, (n, 3, 3))
    i = np.ascontiguousarray(i_pd, np.int64).reshape(n)
    k = np.ascontiguousarray(column, np.int64).reshape(n)
    out = np.empty(n)
    _check(lib.lm_predict_rows(model_args(model), n, p.ctypes.data, R.ctypes.data,
                               i.ctypes.data, k.ctypes.data, out.ctypes.data),
           "lm_predict_rows")
    return out


def angle_shifts(model, position, rotation, velocity, rate, cycle, dt, i_pd, column):
    """intracycle.angle_shifts's model change for M angles of N cycles (M,): C at the
    constant-velocity pose (position[c] + velocity[c] dt, exp([rate[c] dt]x) rotation[c]) minus
    C at (position[c], rotation[c]), c = cycle[m], at photodiode i_pd[m], rotor column
    column[m] = 2 station + rotor.  IndexError on an index out of range."""
    lib = load()
    n = len(position)
    p = _f64(position, (n, 3))
    R = _f64(rotation, (n, 3, 3))
    v = _f64(velocity, (n, 3))
    w = _f64(rate, (n, 3))
    c = np.ascontiguousarray(cycle, np.int64).ravel()
    m = len(c)
    t = _f64(dt, (m,))
    i = np.ascontiguousarray(i_pd, np.int64).reshape(m)
    k = np.ascontiguousarray(column, np.int64).reshape(m)
    out = np.empty(m)
    _check(lib.lm_angle_shifts(model_args(model), n, p.ctypes.data, R.ctypes.data,
                               v.ctypes.data, w.ctypes.data, m, c.ctypes.data, t.ctypes.data,
                               i.ctypes.data, k.ctypes.data, out.ctypes.data),
           "lm_angle_shifts")
    return out


def triangulation_starts(model, angles, rank_rtol, collinear_rtol):
    """initial.triangulation_starts for (N, P, S, 2) angles (NaN: missing): (ok (N,), position
    (N, 3), rotation (N, 3, 3)); position 0 and rotation I where not ok."""
    lib = load()
    n = len(angles)
    a = _f64(angles, (n, model.n_pd * 2 * model.n_st))
    ok = np.empty(n, np.uint8)
    p = np.empty((n, 3))
    R = np.empty((n, 3, 3))
    _check(lib.lm_triangulation_starts(model_args(model), n, a.ctypes.data,
                                       int(model.cal is not None), float(rank_rtol),
                                       float(collinear_rtol), ok.ctypes.data, p.ctypes.data,
                                       R.ctypes.data), "lm_triangulation_starts")
    return ok.view(bool), p, R


def p3p_starts(model, angles, grid, collinear_rtol, disc_rtol, capacity=None):
    """initial.p3p_starts for (N, P, S, 2) angles (NaN: missing) with the depth samples grid
    (G,) of each ray's range: (owner (M,), position (M, 3), rotation (M, 3, 3)), owner
    ascending, each measurement's solutions in numpy's order.  capacity: the solutions the
    first call has room for (default 4 N + 16); more found, the call is repeated with room
    for all."""
    lib = load()
    n = len(angles)
    a = _f64(angles, (n, model.n_pd * 2 * model.n_st))
    g = _f64(grid).ravel()
    cap = 4 * n + 16 if capacity is None else int(capacity)
    count = np.zeros(1, np.int64)
    while True:
        owner = np.empty(cap, np.int64)
        p = np.empty((cap, 3))
        R = np.empty((cap, 3, 3))
        _check(lib.lm_p3p_starts(model_args(model), n, a.ctypes.data, len(g), g.ctypes.data,
                                 float(collinear_rtol), float(disc_rtol), cap,
                                 count.ctypes.data,
                                 owner.ctypes.data, p.ctypes.data, R.ctypes.data),
               "lm_p3p_starts")
        m = int(count[0])
        if m <= cap:
            return owner[:m], p[:m], R[:m]
        cap = m


def consistency_batch(model, errors, position, rotation, mask, prior_hessian=None,
                      rotation_sd=False):
    """consistency.consistency_numpy for N fits: (expected rms residual (N,), covariance
    (N, 6, 6)) under the DeclaredErrors errors, with the whitened prior Hessian prior_hessian
    (N, 6, 6) where given; and, rotation_sd, the 1-sigma orientation uncertainty (N,) in rad
    (sqrt of the largest eigenvalue of the covariance's orientation block; NaN where that
    block is not finite)."""
    lib = load()
    n = len(position)
    S = model.n_st
    p = _f64(position, (n, 3))
    R = _f64(rotation, (n, 3, 3))
    mk = np.ascontiguousarray(np.asarray(mask, bool).reshape(n, model.n_pd * 2 * S))
    sp = _f64(errors.station_position_sigma_m, (S,))
    so = _f64(errors.station_orientation_sigma_rad, (S,))
    off = _f64(errors.rotor_offset_rad, (2 * S,)) if any(errors.rotor_offset_rad) else None
    ph = None if prior_hessian is None else _f64(prior_hessian, (n, 6, 6))
    err = _Errors(float(errors.angle_sigma_rad) ** 2, sp.ctypes.data, so.ctypes.data,
                  float(errors.photodiode_position_sigma_m),
                  None if off is None else off.ctypes.data)
    expected = np.empty(n)
    cov = np.empty((n, 6, 6))
    rsd = np.empty(n) if rotation_sd else None
    _check(lib.lm_consistency_batch(model_args(model), err, n, p.ctypes.data, R.ctypes.data,
                                    mk.ctypes.data, None if ph is None else ph.ctypes.data,
                                    expected.ctypes.data, cov.ctypes.data,
                                    None if rsd is None else rsd.ctypes.data),
           "lm_consistency_batch")
    return (expected, cov, rsd) if rotation_sd else (expected, cov)
