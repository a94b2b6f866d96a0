"""The fast solver: Levenberg-Marquardt on the same posterior as the Nelder-Mead baseline.

State: node position p and rotation matrix R.  Each step solves
(J^T J + lambda diag(J^T J)) d = -J^T r for d = [dp, phi] and moves p += dp,
R = exp([phi]x) R (world-frame increment: no Euler singularity).  r and J are the whitened
data residuals and the prior's residuals (objective.Objective), J analytic (model.py).
"""
from __future__ import annotations

import sys
from contextlib import contextmanager

import numpy as np

from .nelder_mead import SolveResult
from .objective import Objective
from .prior import Prior
from .rotations import exp_so3, wrap_angle

STEP_TOL = 1e-11      # |dp| in m and |phi| in rad below which it has converged
# A step this small that fails to lower the cost while lambda is small: the cost is at its
# rounding floor (~1e-13 rad in orientation at sigma = 2.5 deg; measured), stop.
FLOOR_STEP = 1e-8
# A step whose predicted decrease is below this fraction of the cost cannot be verified (the
# residuals M - C of ~3 rad angles carry ~4e-16 rad of rounding, ~1e-11 of a 65 urad residual):
# converged.
PRED_RTOL = 1e-10
MAX_ITER = 100
# An accepted step that lowers the cost by less than this fraction: converged (a flat valley of
# an ill-conditioned fit, where steps stay above STEP_TOL while gaining nothing; measured on the
# body nodes, whose warm starts otherwise ran to MAX_ITER).
COST_RTOL = 1e-6
# A nearly Gauss-Newton step (lambda at most this) whose predicted decrease is below COST_RTOL of
# the cost is the last one: taken, it would lower the cost by about that and stop on the rule
# above, so it is taken without evaluating it (the pose the same; the cost, rms and Jacobian
# reported are those before it, by less than COST_RTOL apart).  Larger lambdas shrink the step
# and its prediction away from a minimum: there the step is evaluated as any other.
GN_LAMBDA = 1e-3


_DIAG = (np.arange(6), np.arange(6))


def solve_lm(obj: Objective, position: np.ndarray, rotation: np.ndarray, *,
             max_iter: int = MAX_ITER, step_tol: float = STEP_TOL,
             lam0: float = 1e-4) -> SolveResult:
    p = np.array(position, float)
    R = np.array(rotation, float)
    r, J = obj.residuals_and_jacobian(p, R)
    cost = 0.5 * float(r @ r)
    lam = lam0
    fevals, converged, message = 1, False, "max_iter reached"
    it = 0
    solve = np.linalg.solve
    for it in range(1, max_iter + 1):
        H = J.T @ J
        g = J.T @ r
        dH = H.diagonal()
        floor = 1e-12 * max(float(dH.max()), 1e-300)
        if dH.min() < floor:
            dH = np.maximum(dH, floor)
        A = H.copy()
        A[_DIAG] += lam * dH
        d = -solve(A, g)
        pred = -float(g @ d) - 0.5 * float(d @ (H @ d))
        if pred <= PRED_RTOL * cost:
            converged, message = True, "predicted decrease below rounding"
            break
        if lam <= GN_LAMBDA and pred <= COST_RTOL * cost:     # the last step, unevaluated
            p, R = p + d[:3], exp_so3(d[3:]) @ R
            converged, message = True, "predicted decrease below tolerance"
            break
        p_new = p + d[:3]
        R_new = exp_so3(d[3:]) @ R
        r_new, J_new = obj.residuals_and_jacobian(p_new, R_new)
        fevals += 1
        cost_new = 0.5 * float(r_new @ r_new)
        step = float(np.abs(d).max())
        if cost_new <= cost:
            gain = cost - cost_new
            p, R, r, J, cost = p_new, R_new, r_new, J_new, cost_new
            lam = max(lam * 0.1, 1e-12)
            if step < step_tol:
                converged, message = True, "step below tolerance"
                break
            if gain <= COST_RTOL * cost:
                converged, message = True, "cost decrease below tolerance"
                break
        else:
            lam *= 10.0
            if (step < FLOOR_STEP and lam <= 10.0) or lam > 1e10:
                converged, message = True, "no further decrease"
                break
    # orthonormalise away the rounding accumulated by the products
    u, _, vt = np.linalg.svd(R)
    return SolveResult(p, u @ vt, cost, it, fevals, converged, "lm", message)


# ---------------------------------------------------------------------------- many at once
class BatchObjective:
    """The posterior of N measurements of one node, evaluated together.  Missing angles get a
    zero residual row (and zero Jacobian row), which leaves every cost and step unchanged."""

    def __init__(self, model, angles: np.ndarray, sigma: float, prior: Prior | None = None):
        angles = np.asarray(angles, float)
        self.model, self.sigma = model, float(sigma)
        self.prior = prior if prior is not None else Prior.none()
        n = angles.shape[0]
        flat = angles.reshape(n, int(np.prod(angles.shape[1:])))  # (N, m), also for N = 0
        self.mask = ~np.isnan(flat)
        self.m = np.where(self.mask, flat, 0.0)
        self.w = self.mask / self.sigma

    def residuals_and_jacobian(self, position, rotation):
        c, j = predict_with_jacobian_batch(self.model, position, rotation, self.mask)
        r = wrap_angle(self.m - c.reshape(self.m.shape)) * self.w
        jac = j.reshape(self.m.shape + (6,)) * (-self.w[..., None])
        if self.prior.active:
            rp, jp = self.prior.residuals_batch(position, rotation)
            r = np.concatenate([r, rp], axis=1)
            jac = np.concatenate([jac, jp], axis=1)
        return r, jac


def predict_with_jacobian_batch(model, position, rotation, mask, backend: str | None = None):
    """model.predict_with_jacobian for N poses ((N, 3), (N, 3, 3)), compiled unless the
    backend (default BATCH_BACKEND) is "numpy"; the compiled one evaluates only the angles
    present (mask (N, P, S, 2) or (N, P S 2)) and leaves 0 elsewhere."""
    if runs_compiled(backend) and len(position):
        return _KERNEL.predict_with_jacobian_batch(model, position, rotation, mask)
    return model.predict_with_jacobian(position, rotation)


def data_normal_batch(bobj: BatchObjective, position, rotation, backend: str | None = None):
    """The data rows of bobj's posterior at N poses, the prior left out: (cost (N,) 0.5 |r|^2
    of the whitened rows, rms (N,) their residual in rad, H (N, 6, 6) = J^T J of the whitened
    rows).  What the final checks read, without the (N, M, 6) Jacobian: compiled
    (lm_data_normal_batch) unless the backend (default BATCH_BACKEND) is "numpy", which takes
    the data rows of residuals_and_jacobian, the reference (tests/test_lm_core.py)."""
    if runs_compiled(backend) and len(position):
        return _KERNEL.data_normal_batch(bobj.model, bobj.m, bobj.w, position, rotation)
    c, j = predict_with_jacobian_batch(bobj.model, position, rotation, bobj.mask, backend="numpy")
    r = np.where(bobj.mask, wrap_angle(bobj.m - c.reshape(bobj.m.shape)), 0.0) * bobj.w
    jac = j.reshape(bobj.m.shape + (6,)) * bobj.w[..., None]
    e = r * bobj.sigma
    rms = np.sqrt((e * e).sum(axis=1) / np.maximum(bobj.mask.sum(axis=1), 1))
    return 0.5 * (r * r).sum(axis=1), rms, jac.transpose(0, 2, 1) @ jac


def predict_rows(model, position, rotation, i_pd, i_st, i_rot, backend: str | None = None):
    """One angle per pose: model.predict(position[m], rotation[m])[i_pd[m], i_st[m], i_rot[m]]
    for M poses (M,), compiled unless the backend (default BATCH_BACKEND) is "numpy"."""
    if runs_compiled(backend) and len(position):
        return _KERNEL.predict_rows(model, position, rotation, i_pd,
                                    2 * np.asarray(i_st, np.int64) + np.asarray(i_rot, np.int64))
    return model.predict(position, rotation)[np.arange(len(position)), i_pd, i_st, i_rot]


def runs_compiled(backend: str | None = None) -> bool:
    """Whether a kernel call with this backend (default BATCH_BACKEND) runs in C: "compiled"
    asked for and the library built; else it runs the numpy reference."""
    return (backend or BATCH_BACKEND) == "compiled" and compiled_available()


def compiled_available() -> bool:
    """Whether the compiled kernel (estimator/lm_core.c through estimator.lm_core) is built.
    Not built: the numpy path, with a one-line warning on stderr the first time."""
    global _KERNEL
    if _KERNEL is None:
        from . import lm_core
        try:
            lm_core.load()
            _KERNEL = lm_core
        except lm_core.LibraryMissing as e:
            sys.stderr.write(f"warning: {e}; the estimator runs its numpy reference, slower\n")
            _KERNEL = False
    return _KERNEL is not False


_KERNEL = None
# "compiled" (estimator.lm_core, the C kernel, when built) or "numpy" (the reference): what
# solve_lm_batch runs.  Set by the caller (the bench, the tests; `using`).
BATCH_BACKEND = "compiled"


def choose_backend() -> str:
    """The backend the estimator runs: BATCH_BACKEND, "numpy" where the C kernel is not
    built.  The C kernel loads in ~1 ms and is faster than numpy at every job size
    (lhtwin bench estimate), so no job is too small for it."""
    return "compiled" if runs_compiled() else "numpy"


@contextmanager
def using(backend: str):
    """BATCH_BACKEND set to backend within the block."""
    global BATCH_BACKEND
    old, BATCH_BACKEND = BATCH_BACKEND, backend
    try:
        yield
    finally:
        BATCH_BACKEND = old


def warm_up() -> None:
    """Load the compiled kernel (a dlopen; nothing to compile), so that a timed run does not
    pay for it."""
    compiled_available()


def solve_lm_batch(bobj: BatchObjective, position: np.ndarray, rotation: np.ndarray, *,
                   max_iter: int = MAX_ITER, step_tol: float = STEP_TOL, lam0: float = 1e-4,
                   backend: str | None = None, with_rms: bool = False,
                   with_normal: bool = False):
    """LM on N measurements at once (same algorithm and stopping rules as solve_lm, each
    measurement with its own lambda).  Returns (position (N, 3), rotation (N, 3, 3),
    cost (N,), iterations (N,), converged (N,)), and the data rms residual (N,) with_rms;
    with_normal (implies with_rms), also data_normal_batch's cost (N,) and H (N, 6, 6) of the
    data rows at the solution (the compiled solver takes them from its last Jacobian).
    backend: "compiled" (default BATCH_BACKEND) or "numpy", the reference it is tested equal
    to (tests/test_lm_core.py)."""
    with_rms = with_rms or with_normal
    if runs_compiled(backend):
        n = len(position)
        if n == 0:
            e = np.zeros(0)
            out = (np.zeros((0, 3)), np.zeros((0, 3, 3)), e, np.zeros(0, int), np.zeros(0, bool))
            out = out + (e,) if with_rms else out
            return out + (e, np.zeros((0, 6, 6))) if with_normal else out
        res = _KERNEL.solve_batch(
            bobj.model, bobj.prior, bobj.m, bobj.w, position, rotation, max_iter, step_tol,
            lam0, PRED_RTOL, COST_RTOL, FLOOR_STEP, GN_LAMBDA, with_normal=with_normal)
        return res if with_rms else res[:5]
    out = solve_lm_batch_numpy(bobj, position, rotation, max_iter=max_iter, step_tol=step_tol,
                               lam0=lam0, evaluated=True)
    out, p_ev, R_ev = out[:5], out[5], out[6]
    if not with_rms:
        return out
    # at the last evaluated pose, as the compiled solver's (before an unevaluated last step)
    cost_d, rms, H = data_normal_batch(bobj, p_ev, R_ev, backend="numpy")
    return out + (rms, cost_d, H) if with_normal else out + (rms,)


def solve_lm_batch_numpy(bobj: BatchObjective, position: np.ndarray, rotation: np.ndarray, *,
                         max_iter: int = MAX_ITER, step_tol: float = STEP_TOL,
                         lam0: float = 1e-4, evaluated: bool = False):
    """solve_lm_batch in numpy: the reference of the compiled kernel.  evaluated: also the
    last evaluated poses (position, rotation), those before an unevaluated last step
    (GN_LAMBDA), the returned ones elsewhere."""
    p = np.array(position, float)
    R = np.array(rotation, float)
    p_ev, R_ev = p.copy(), R.copy()
    unevaluated = np.zeros(p.shape[0], bool)           # ended on an unevaluated last step
    n = p.shape[0]
    r, J = bobj.residuals_and_jacobian(p, R)
    cost = 0.5 * np.einsum("nr,nr->n", r, r)
    lam = np.full(n, lam0)
    active = np.ones(n, bool)
    iters = np.zeros(n, int)
    eye = np.eye(6)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        Ja, ra = J[idx], r[idx]
        JaT = Ja.transpose(0, 2, 1)
        H = JaT @ Ja
        g = (JaT @ ra[..., None])[..., 0]
        dH = np.einsum("nii->ni", H)
        dH = np.maximum(dH, 1e-12 * np.maximum(dH.max(axis=1, keepdims=True), 1e-300))
        d = -np.linalg.solve(H + lam[idx, None, None] * dH[:, :, None] * eye, g[..., None])[..., 0]
        pred = -np.einsum("ni,ni->n", g, d) - 0.5 * np.einsum("ni,ni->n", d, (H @ d[..., None])[..., 0])
        flat = pred <= PRED_RTOL * cost[idx]
        last = ~flat & (lam[idx] <= GN_LAMBDA) & (pred <= COST_RTOL * cost[idx])
        if last.any():                                  # the last step, unevaluated
            il = idx[last]
            p_ev[il], R_ev[il], unevaluated[il] = p[il], R[il], True
            p[il] = p[il] + d[last, :3]
            R[il] = exp_so3(d[last, 3:]) @ R[il]
        if (flat | last).any():
            active[idx[flat | last]] = False
            keep = ~(flat | last)
            idx, d, H, g = idx[keep], d[keep], H[keep], g[keep]
            if idx.size == 0:
                break
        p_new = p[idx] + d[:, :3]
        R_new = exp_so3(d[:, 3:]) @ R[idx]
        r_new, J_new = bobj_sub(bobj, idx).residuals_and_jacobian(p_new, R_new)
        cost_new = 0.5 * np.einsum("nr,nr->n", r_new, r_new)
        iters[idx] += 1
        step = np.abs(d).max(axis=1)
        acc = cost_new <= cost[idx]
        flat_gain = acc & (cost[idx] - cost_new <= COST_RTOL * cost_new)
        ia = idx[acc]
        p[ia], R[ia], r[ia], J[ia], cost[ia] = p_new[acc], R_new[acc], r_new[acc], J_new[acc], \
            cost_new[acc]
        lam[ia] = np.maximum(lam[ia] * 0.1, 1e-12)
        rej = ~acc
        lam[idx[rej]] *= 10.0
        done = (acc & ((step < step_tol) | flat_gain)) | \
            (rej & (((step < FLOOR_STEP) & (lam[idx] <= 10.0)) | (lam[idx] > 1e10)))
        active[idx[done]] = False
    # orthonormalise away the products' rounding: one Newton step of the polar decomposition
    # (R (3 I - R^T R) / 2, exact to the square of a ~1e-15 drift; the SVD's polar factor)
    p_ev[~unevaluated], R_ev[~unevaluated] = p[~unevaluated], R[~unevaluated]
    R = 0.5 * R @ (3.0 * np.eye(3) - np.swapaxes(R, 1, 2) @ R)
    return (p, R, cost, iters, ~active) + ((p_ev, R_ev) if evaluated else ())


def bobj_sub(bobj: BatchObjective, idx: np.ndarray) -> BatchObjective:
    """The same objective restricted to measurements idx (no copy of the model)."""
    sub = BatchObjective.__new__(BatchObjective)
    sub.model, sub.sigma, sub.prior = bobj.model, bobj.sigma, bobj.prior
    sub.mask, sub.m, sub.w = bobj.mask[idx], bobj.m[idx], bobj.w[idx]
    return sub
