/* The batched Levenberg-Marquardt of the pose estimator: see lm_core.h.
 *
 * Each measurement is solved on its own (its own lambda), the residual rows restricted to the
 * angles present: a missing angle is a zero row of the reference (lm.BatchObjective), which
 * adds nothing to any sum, so leaving it out changes no cost, step or stop.  The 6x6 damped
 * normal equations are solved by Gaussian elimination with partial pivoting (what LAPACK's
 * gesv, behind numpy.linalg.solve, does); the two paths agree to rounding wherever the
 * iterations take the same branches and to the solver's tolerance otherwise.
 */
#include "lm_core.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define PI 3.14159265358979323846

size_t lm_sizeof(unsigned which)
{
    switch (which) {
    case 0: return sizeof(lm_model_t);
    case 1: return sizeof(lm_prior_t);
    case 2: return sizeof(lm_options_t);
    case 3: return LM_CORE_VERSION;
    default: return 0;
    }
}

/* (x mod y) with the sign of y, as Python's % and numpy.mod. */
static double mod_floor(double x, double y)
{
    double r = fmod(x, y);
    if (r != 0.0) {
        if ((r < 0.0) != (y < 0.0))
            r += y;
    } else {
        r = copysign(0.0, y);
    }
    return r;
}

/* lighthouse.geometry.wrap_angle: to (-pi, pi].  pi - a already in [0, 2 pi) is its own
 * remainder (fmod returns it exactly), so the common case skips fmod bit for bit. */
static double wrap_angle(double a)
{
    const double x = PI - a;
    return PI - (x >= 0.0 && x < 2.0 * PI ? x : mod_floor(x, 2.0 * PI));
}

/* MeasurementModel._fused for the world point x and rotor column k: the angle, and its
 * gradient in the world gw (3,) unless gw is NULL. */
static double rotor_angle(const lm_model_t *md, const double x[3], int64_t k, double gw[3])
{
    const double *A = md->A + 9 * k, *t = md->centre + 3 * k;
    const double d0 = x[0] - t[0], d1 = x[1] - t[1], d2 = x[2] - t[2];
    const double a = A[0] * d0 + A[1] * d1 + A[2] * d2;
    const double b = A[3] * d0 + A[4] * d1 + A[5] * d2;
    const double c = A[6] * d0 + A[7] * d1 + A[8] * d2;
    const double ax = atan2(b, a), ay = atan2(c, a);
    const double iab = 1.0 / (a * a + b * b), iac = 1.0 / (a * a + c * c);
    const double inv_r = sqrt(iab);
    const double ctan = md->tan_tilt[k], ccurve = md->curve[k], cgm = md->gibmag[k];
    double ut = c * inv_r * ctan;
    /* the tilt term leaves [-1, 1] within |tilt| of the rotor axis: clipped, slope 0 there */
    if (ut > 1.0)
        ut = 1.0;
    else if (ut < -1.0)
        ut = -1.0;
    const double tilt = asin(ut);
    const double phase_g = ax + md->gibphase[k];
    const double f = (ax - tilt) + cgm * sin(phase_g) - (md->phase[k] + ccurve * ay * ay);
    if (!gw)
        return f;
    const double one_m = 1.0 - ut * ut;
    const double dasin = one_m > 0.0 ? 1.0 / sqrt(one_m) : 0.0;
    const double k1 = (1.0 + cgm * cos(phase_g)) * iab;   /* f_ax / (a^2 + b^2) */
    const double k2 = -2.0 * ccurve * ay * iac;            /* f_ay / (a^2 + c^2) */
    const double k3 = dasin * ctan * inv_r;
    const double k4 = k3 * c * iab;
    const double g0 = k4 * a - k1 * b - k2 * c;
    const double g1 = k1 * a + k4 * b;
    const double g2 = k2 * a - k3;
    gw[0] = g0 * A[0] + g1 * A[3] + g2 * A[6];
    gw[1] = g0 * A[1] + g1 * A[4] + g2 * A[7];
    gw[2] = g0 * A[2] + g1 * A[5] + g2 * A[8];
    return f;
}

/* Photodiode i at (p, R): its lever arm q = R pd_i and world point x = p + q. */
static void world_point(const lm_model_t *md, const double p[3], const double R[9], int64_t i,
                        double q[3], double x[3])
{
    const double *pd = md->pd + 3 * i;
    q[0] = R[0] * pd[0] + R[1] * pd[1] + R[2] * pd[2];
    q[1] = R[3] * pd[0] + R[4] * pd[1] + R[5] * pd[2];
    q[2] = R[6] * pd[0] + R[7] * pd[1] + R[8] * pd[2];
    x[0] = p[0] + q[0];
    x[1] = p[1] + q[1];
    x[2] = p[2] + q[2];
}

/* The angle of photodiode i on column k at (p, R) and its Jacobian row jr (6,) with respect
 * to [position, phi]: d p_world / d phi = -[q]x, so the phi part is q x gw. */
static double angle_row(const lm_model_t *md, const double p[3], const double R[9], int64_t i,
                        int64_t k, double jr[6])
{
    double q[3], x[3], gw[3];
    world_point(md, p, R, i, q, x);
    const double f = rotor_angle(md, x, k, gw);
    jr[0] = gw[0];
    jr[1] = gw[1];
    jr[2] = gw[2];
    jr[3] = q[1] * gw[2] - q[2] * gw[1];
    jr[4] = q[2] * gw[0] - q[0] * gw[2];
    jr[5] = q[0] * gw[1] - q[1] * gw[0];
    return f;
}

/* Whitened residuals r and Jacobian J (rows x 6) at (p, R) for the n_rows present angles
 * (row[j] = i K + k, their angles mj and weights wj), then the prior's rows; returns the
 * cost 0.5 |r|^2 (summed in row order, as the reference). */
static double eval(const lm_model_t *md, const lm_prior_t *pr, const double p[3],
                   const double R[9], int64_t n_rows, const int64_t *row, const double *mj,
                   const double *wj, double *r, double *J)
{
    const int64_t K = md->n_col;
    double cost = 0.0;
    int64_t j = 0;
    for (; j < n_rows; j++) {
        double *jr = J + 6 * j;
        const double f = angle_row(md, p, R, row[j] / K, row[j] % K, jr);
        const double wk = wj[j];
        r[j] = wrap_angle(mj[j] - f) * wk;
        cost += 0.5 * r[j] * r[j];
        for (int c = 0; c < 6; c++)
            jr[c] *= -wk;
    }
    if (pr->up_cone >= 0.0) {        /* Prior.residuals_batch, upright */
        double *jr = J + 6 * j;
        double nz = R[8];
        if (nz > 1.0)
            nz = 1.0;
        else if (nz < -1.0)
            nz = -1.0;
        const double excess = acos(nz) - pr->up_cone;
        memset(jr, 0, 6 * sizeof(double));
        if (excess > 0.0) {
            r[j] = excess / pr->up_width;
            double s = hypot(R[2], R[5]);
            if (s < 1e-12)
                s = 1e-12;
            jr[3] = -R[5] / s / pr->up_width;
            jr[4] = R[2] / s / pr->up_width;
        } else {
            r[j] = 0.0;
        }
        cost += 0.5 * r[j] * r[j];
        j++;
    }
    if (pr->pos_sigma > 0.0) {       /* Gaussian position term */
        for (int a = 0; a < 3; a++, j++) {
            double *jr = J + 6 * j;
            r[j] = (p[a] - pr->pos_mean[a]) / pr->pos_sigma;
            memset(jr, 0, 6 * sizeof(double));
            jr[a] = 1.0 / pr->pos_sigma;
            cost += 0.5 * r[j] * r[j];
        }
    }
    return cost;
}

/* H = J^T J, g = J^T r over n rows. */
static void normal_equations(int64_t n, const double *r, const double *J, double H[36],
                             double g[6])
{
    for (int a = 0; a < 6; a++) {
        double s = 0.0;
        for (int64_t i = 0; i < n; i++)
            s += J[6 * i + a] * r[i];
        g[a] = s;
        for (int b = a; b < 6; b++) {
            s = 0.0;
            for (int64_t i = 0; i < n; i++)
                s += J[6 * i + a] * J[6 * i + b];
            H[6 * a + b] = s;
            H[6 * b + a] = s;
        }
    }
}

/* d = -M^-1 g for the 6x6 M (overwritten), Gaussian elimination with partial pivoting. */
static void solve6(double M[36], const double g[6], double d[6])
{
    double b[6];
    for (int i = 0; i < 6; i++)
        b[i] = -g[i];
    for (int col = 0; col < 6; col++) {
        int piv = col;
        double best = fabs(M[6 * col + col]);
        for (int rr = col + 1; rr < 6; rr++) {
            if (fabs(M[6 * rr + col]) > best) {
                best = fabs(M[6 * rr + col]);
                piv = rr;
            }
        }
        if (piv != col) {
            for (int cc = 0; cc < 6; cc++) {
                const double tmp = M[6 * col + cc];
                M[6 * col + cc] = M[6 * piv + cc];
                M[6 * piv + cc] = tmp;
            }
            const double tmp = b[col];
            b[col] = b[piv];
            b[piv] = tmp;
        }
        for (int rr = col + 1; rr < 6; rr++) {
            const double f = M[6 * rr + col] / M[6 * col + col];
            if (f != 0.0) {
                for (int cc = col; cc < 6; cc++)
                    M[6 * rr + cc] -= f * M[6 * col + cc];
                b[rr] -= f * b[col];
            }
        }
    }
    for (int rr = 5; rr >= 0; rr--) {
        double s = b[rr];
        for (int cc = rr + 1; cc < 6; cc++)
            s -= M[6 * rr + cc] * d[cc];
        d[rr] = s / M[6 * rr + rr];
    }
}

/* out = exp([phi]x) R: lm._exp_so3_batch's Rodrigues formula, I + a K + b K^2. */
static void exp_times(const double phi[3], const double R[9], double out[9])
{
    const double x = phi[0], y = phi[1], z = phi[2];
    const double th2 = x * x + y * y + z * z;
    double a, b;
    if (th2 < 1e-16) {
        a = 1.0 - th2 / 6.0;
        b = 0.5 - th2 / 24.0;
    } else {
        const double th = sqrt(th2);
        a = sin(th) / th;
        b = (1.0 - cos(th)) / th2;
    }
    double E[9];
    E[0] = 1.0 - b * (y * y + z * z);
    E[4] = 1.0 - b * (x * x + z * z);
    E[8] = 1.0 - b * (x * x + y * y);
    E[1] = b * x * y - a * z;
    E[3] = b * x * y + a * z;
    E[2] = b * x * z + a * y;
    E[6] = b * x * z - a * y;
    E[5] = b * y * z - a * x;
    E[7] = b * y * z + a * x;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            out[3 * i + j] = E[3 * i] * R[j] + E[3 * i + 1] * R[3 + j] + E[3 * i + 2] * R[6 + j];
}

/* One Newton step of the polar decomposition, R (3 I - R^T R) / 2: the rotation nearest R to
 * the square of its ~1e-15 drift from orthonormal. */
static void orthonormalise(double R[9])
{
    double Rc[9], T[9];
    memcpy(Rc, R, sizeof Rc);
    for (int l = 0; l < 3; l++)
        for (int j = 0; j < 3; j++)
            T[3 * l + j] = (l == j ? 3.0 : 0.0)
                - (Rc[l] * Rc[j] + Rc[3 + l] * Rc[3 + j] + Rc[6 + l] * Rc[6 + j]);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            R[3 * i + j] = 0.5 * (Rc[3 * i] * T[j] + Rc[3 * i + 1] * T[3 + j]
                                  + Rc[3 * i + 2] * T[6 + j]);
}

static int model_ok(const lm_model_t *md)
{
    return md && md->n_pd > 0 && md->n_col > 0 && md->pd && md->A && md->centre && md->phase
        && md->tan_tilt && md->curve && md->gibmag && md->gibphase;
}

int lm_solve_batch(const lm_model_t *md, const lm_prior_t *pr, const lm_options_t *opt,
                   int64_t n, const double *m, const double *w, double *p, double *R,
                   double *cost_out, int64_t *iters_out, uint8_t *conv_out, double *rms_out)
{
    if (!model_ok(md) || !pr || !opt || n < 0)
        return LM_EARG;
    if (n == 0)
        return LM_OK;
    const int64_t M = md->n_pd * md->n_col;
    const int64_t n_prior = (pr->up_cone >= 0.0 ? 1 : 0) + (pr->pos_sigma > 0.0 ? 3 : 0);
    const int64_t cap = M + n_prior;
    /* one allocation for the whole batch: rows present, their angles and weights, two
     * residual / Jacobian sets (the current pose and the trial) */
    int64_t *row = malloc((size_t)M * sizeof *row);
    double *work = malloc((size_t)(2 * M + 14 * cap) * sizeof *work);
    if (!row || !work) {
        free(row);
        free(work);
        return LM_ENOMEM;
    }
    double *mj = work, *wj = mj + M;
    double *r = wj + M, *r2 = r + cap, *J = r2 + cap, *J2 = J + 6 * cap;
    for (int64_t s = 0; s < n; s++) {
        const double *ms = m + s * M, *ws = w + s * M;
        double *ps = p + 3 * s, *Rs = R + 9 * s;
        int64_t nr = 0;
        for (int64_t i = 0; i < M; i++) {
            if (ws[i] != 0.0) {
                row[nr] = i;
                mj[nr] = ms[i];
                wj[nr] = ws[i];
                nr++;
            }
        }
        const int64_t rows = nr + n_prior;
        double *rc = r, *rt = r2, *Jc = J, *Jt = J2;
        double cost = eval(md, pr, ps, Rs, nr, row, mj, wj, rc, Jc);
        double lam = opt->lam0;
        int conv = 0;
        int64_t iters = 0;
        for (int64_t it = 0; it < opt->max_iter; it++) {
            double H[36], Ad[36], g[6], d[6], Hd[6], pn[3], Rn[9];
            normal_equations(rows, rc, Jc, H, g);
            double dmax = 0.0;
            for (int a = 0; a < 6; a++)
                dmax = fmax(dmax, H[7 * a]);
            const double floor_ = 1e-12 * fmax(dmax, 1e-300);
            memcpy(Ad, H, sizeof Ad);
            for (int a = 0; a < 6; a++)
                Ad[7 * a] += lam * fmax(H[7 * a], floor_);
            solve6(Ad, g, d);
            double gd = 0.0, dHd = 0.0;
            for (int a = 0; a < 6; a++) {
                double s6 = 0.0;
                for (int b = 0; b < 6; b++)
                    s6 += H[6 * a + b] * d[b];
                Hd[a] = s6;
            }
            for (int a = 0; a < 6; a++) {
                gd += g[a] * d[a];
                dHd += d[a] * Hd[a];
            }
            const double pred = -gd - 0.5 * dHd;
            if (pred <= opt->pred_rtol * cost) {   /* a decrease below rounding */
                conv = 1;
                break;
            }
            for (int a = 0; a < 3; a++)
                pn[a] = ps[a] + d[a];
            exp_times(d + 3, Rs, Rn);
            const double cost_new = eval(md, pr, pn, Rn, nr, row, mj, wj, rt, Jt);
            iters++;
            double step = 0.0;
            for (int a = 0; a < 6; a++)
                step = fmax(step, fabs(d[a]));
            if (cost_new <= cost) {
                const int flat_gain = cost - cost_new <= opt->cost_rtol * cost_new;
                memcpy(ps, pn, sizeof pn);
                memcpy(Rs, Rn, sizeof Rn);
                double *tr = rc, *tJ = Jc;
                rc = rt;
                rt = tr;
                Jc = Jt;
                Jt = tJ;
                cost = cost_new;
                lam = fmax(lam * 0.1, 1e-12);
                if (step < opt->step_tol || flat_gain) {
                    conv = 1;
                    break;
                }
            } else {
                lam *= 10.0;
                if ((step < opt->floor_step && lam <= 10.0) || lam > 1e10) {
                    conv = 1;
                    break;
                }
            }
        }
        /* the data rms at the returned pose before orthonormalising (as lm._solve) */
        double s2 = 0.0;
        for (int64_t j = 0; j < nr; j++) {
            const double e = rc[j] / wj[j];
            s2 += e * e;
        }
        rms_out[s] = sqrt(s2 / (double)(nr > 0 ? nr : 1));
        orthonormalise(Rs);
        cost_out[s] = cost;
        iters_out[s] = iters;
        conv_out[s] = (uint8_t)conv;
    }
    free(row);
    free(work);
    return LM_OK;
}

int lm_predict_with_jacobian_batch(const lm_model_t *md, int64_t n, const double *p,
                                   const double *R, const uint8_t *mask, double *C, double *J)
{
    if (!model_ok(md) || n < 0)
        return LM_EARG;
    const int64_t P = md->n_pd, K = md->n_col, M = P * K;
    memset(C, 0, (size_t)(n * M) * sizeof *C);
    memset(J, 0, (size_t)(n * M * 6) * sizeof *J);
    for (int64_t s = 0; s < n; s++)
        for (int64_t i = 0; i < P; i++)
            for (int64_t k = 0; k < K; k++) {
                const int64_t at = s * M + i * K + k;
                if (mask[at])
                    C[at] = angle_row(md, p + 3 * s, R + 9 * s, i, k, J + 6 * at);
            }
    return LM_OK;
}

int lm_predict_rows(const lm_model_t *md, int64_t n, const double *p, const double *R,
                    const int64_t *pd_index, const int64_t *col, double *out)
{
    if (!model_ok(md) || n < 0)
        return LM_EARG;
    for (int64_t s = 0; s < n; s++) {
        if (pd_index[s] < 0 || pd_index[s] >= md->n_pd || col[s] < 0 || col[s] >= md->n_col)
            return LM_EINDEX;
        double q[3], x[3];
        world_point(md, p + 3 * s, R + 9 * s, pd_index[s], q, x);
        out[s] = rotor_angle(md, x, col[s], NULL);
    }
    return LM_OK;
}
