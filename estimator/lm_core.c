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

#include <float.h>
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
    case 4: return sizeof(lm_errors_t);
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

/* The world point x in rotor column k's (a, b, c) frame: A_k (x - centre_k).  atan2(b, a) is
 * the ideal angle (lighthouse.geometry.ideal_angles: azimuth for rotor 0, elevation for 1). */
static void rotor_frame(const lm_model_t *md, const double x[3], int64_t k, double abc[3])
{
    const double *A = md->A + 9 * k, *t = md->centre + 3 * k;
    const double d0 = x[0] - t[0], d1 = x[1] - t[1], d2 = x[2] - t[2];
    abc[0] = A[0] * d0 + A[1] * d1 + A[2] * d2;
    abc[1] = A[3] * d0 + A[4] * d1 + A[5] * d2;
    abc[2] = A[6] * d0 + A[7] * d1 + A[8] * d2;
}

/* MeasurementModel._fused for rotor column k at the point (a, b, c) in that rotor's frame,
 * ax = atan2(b, a) and ay = atan2(c, a) given: the angle, and its gradient in the world gw
 * (3,) unless gw is NULL.  The two rotors of a station share them: column 2 s + 1's frame is
 * (a, c, -b) of column 2 s's (lighthouse.geometry.measured_angles), so its ax and ay are
 * column 2 s's ay and -ax (atan2 is odd in its first argument). */
static double rotor_angle_abc(const lm_model_t *md, int64_t k, double a, double b, double c,
                              double ax, double ay, double gw[3])
{
    const double *A = md->A + 9 * k;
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

/* rotor_angle_abc for the world point x. */
static double rotor_angle(const lm_model_t *md, const double x[3], int64_t k, double gw[3])
{
    double abc[3];
    rotor_frame(md, x, k, abc);
    return rotor_angle_abc(md, k, abc[0], abc[1], abc[2], atan2(abc[1], abc[0]),
                           atan2(abc[2], abc[0]), gw);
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
 * to [position, phi]: d p_world / d phi = -[q]x, so the phi part is q x gw.  x: the world
 * point, out. */
static double angle_row(const lm_model_t *md, const double p[3], const double R[9], int64_t i,
                        int64_t k, double jr[6], double x[3])
{
    double q[3], gw[3];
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

/* angle_row for both rotors of one station, columns k (even) and k + 1, from one world
 * point and one pair of atan2 (rotor_angle_abc); f[2], jr0, jr1 (6,) out. */
static void angle_row_pair(const lm_model_t *md, const double p[3], const double R[9],
                           int64_t i, int64_t k, double f[2], double jr0[6], double jr1[6])
{
    double q[3], x[3], abc[3], gw[3];
    world_point(md, p, R, i, q, x);
    rotor_frame(md, x, k, abc);
    const double ax = atan2(abc[1], abc[0]), ay = atan2(abc[2], abc[0]);
    double *jr[2] = {jr0, jr1};
    for (int r = 0; r < 2; r++) {
        f[r] = r == 0 ? rotor_angle_abc(md, k, abc[0], abc[1], abc[2], ax, ay, gw)
                      : rotor_angle_abc(md, k + 1, abc[0], abc[2], -abc[1], ay, -ax, gw);
        jr[r][0] = gw[0];
        jr[r][1] = gw[1];
        jr[r][2] = gw[2];
        jr[r][3] = q[1] * gw[2] - q[2] * gw[1];
        jr[r][4] = q[2] * gw[0] - q[0] * gw[2];
        jr[r][5] = q[0] * gw[1] - q[1] * gw[0];
    }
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
    while (j < n_rows) {
        const int64_t i = row[j] / K, k = row[j] % K;
        double f[2];
        int m = 1;                             /* rows done: 2 for both rotors of a station */
        if (k % 2 == 0 && j + 1 < n_rows && row[j + 1] == row[j] + 1) {
            angle_row_pair(md, p, R, i, k, f, J + 6 * j, J + 6 * (j + 1));
            m = 2;
        } else {
            double x[3];
            f[0] = angle_row(md, p, R, i, k, J + 6 * j, x);
        }
        for (int e = 0; e < m; e++, j++) {
            double *jr = J + 6 * j;
            const double wk = wj[j];
            r[j] = wrap_angle(mj[j] - f[e]) * wk;
            cost += 0.5 * r[j] * r[j];
            for (int c = 0; c < 6; c++)
                jr[c] *= -wk;
        }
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

/* H = J^T J, g = J^T r (unless g is NULL) over n rows. */
static void normal_equations(int64_t n, const double *r, const double *J, double H[36],
                             double g[6])
{
    for (int a = 0; a < 6; a++) {
        double s = 0.0;
        if (g) {
            for (int64_t i = 0; i < n; i++)
                s += J[6 * i + a] * r[i];
            g[a] = s;
        }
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
                   double *cost_out, int64_t *iters_out, uint8_t *conv_out, double *rms_out,
                   double *data_cost_out, double *data_H_out)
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
            if (lam <= opt->gn_lambda && pred <= opt->cost_rtol * cost) {
                /* the last step (lm.GN_LAMBDA): taken unevaluated */
                memcpy(ps, pn, sizeof pn);
                memcpy(Rs, Rn, sizeof Rn);
                conv = 1;
                break;
            }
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
        if (data_H_out) {                  /* the data rows of the last Jacobian */
            double *H = data_H_out + 36 * s, c = 0.0;
            normal_equations(nr, rc, Jc, H, NULL);
            for (int64_t j = 0; j < nr; j++)
                c += 0.5 * rc[j] * rc[j];
            if (data_cost_out)
                data_cost_out[s] = c;
        }
        orthonormalise(Rs);
        cost_out[s] = cost;
        iters_out[s] = iters;
        conv_out[s] = (uint8_t)conv;
    }
    free(row);
    free(work);
    return LM_OK;
}

int lm_data_normal_batch(const lm_model_t *md, int64_t n, const double *m, const double *w,
                         const double *p, const double *R, double *cost_out, double *rms_out,
                         double *H_out)
{
    if (!model_ok(md) || n < 0)
        return LM_EARG;
    const int64_t K = md->n_col, M = md->n_pd * K;
    for (int64_t s = 0; s < n; s++) {
        const double *ms = m + s * M, *ws = w + s * M;
        double *H = H_out + 36 * s;
        double cost = 0.0, s2 = 0.0;
        int64_t nr = 0;
        memset(H, 0, 36 * sizeof *H);
        for (int64_t j = 0; j < M; j++) {
            if (ws[j] == 0.0)
                continue;
            double jr[2][6], f[2], x[3];
            int m = 1;                         /* both rotors of a station: one world point */
            if ((j % K) % 2 == 0 && j + 1 < M && ws[j + 1] != 0.0) {
                angle_row_pair(md, p + 3 * s, R + 9 * s, j / K, j % K, f, jr[0], jr[1]);
                m = 2;
            } else {
                f[0] = angle_row(md, p + 3 * s, R + 9 * s, j / K, j % K, jr[0], x);
            }
            for (int e_ = 0; e_ < m; e_++) {
                const double wj = ws[j + e_];
                const double e = wrap_angle(ms[j + e_] - f[e_]), r = e * wj;
                cost += 0.5 * r * r;
                s2 += e * e;
                nr++;
                for (int a = 0; a < 6; a++) {
                    const double ja = jr[e_][a] * wj;
                    for (int b = a; b < 6; b++)
                        H[6 * a + b] += ja * jr[e_][b] * wj;
                }
            }
            j += m - 1;
        }
        for (int a = 0; a < 6; a++)
            for (int b = 0; b < a; b++)
                H[6 * a + b] = H[6 * b + a];
        cost_out[s] = cost;
        rms_out[s] = sqrt(s2 / (double)(nr > 0 ? nr : 1));
    }
    return LM_OK;
}

int lm_plausible_batch(const lm_model_t *md, int64_t n, const double *p, const double *R,
                       const uint8_t *seen, const double *normals, double max_range,
                       uint8_t *out)
{
    if (!model_ok(md) || n < 0)
        return LM_EARG;
    const int64_t P = md->n_pd, S = md->n_col / 2;
    for (int64_t s = 0; s < n; s++) {
        const double *Rs = R + 9 * s;
        const uint8_t *sn = seen + s * P * S;
        int ok = 1;
        for (int64_t i = 0; i < P && ok; i++) {
            double q[3], x[3], nw[3];
            world_point(md, p + 3 * s, Rs, i, q, x);
            const double *nb = normals + 3 * i;
            for (int a = 0; a < 3; a++)
                nw[a] = Rs[3 * a] * nb[0] + Rs[3 * a + 1] * nb[1] + Rs[3 * a + 2] * nb[2];
            for (int64_t st = 0; st < S && ok; st++) {
                if (!sn[i * S + st])
                    continue;
                double abc[3];
                rotor_frame(md, x, 2 * st, abc);          /* column 2 st: the station frame */
                const double *t = md->centre + 6 * st;
                const double d0 = t[0] - x[0], d1 = t[1] - x[1], d2 = t[2] - x[2];
                const double dist = sqrt(d0 * d0 + d1 * d1 + d2 * d2);
                const double facing = nw[0] * d0 + nw[1] * d1 + nw[2] * d2;
                ok = abc[0] > 0.0 && dist < max_range && facing > 0.0;
            }
        }
        out[s] = (uint8_t)ok;
    }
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
                double x[3];
                if (mask[at])
                    C[at] = angle_row(md, p + 3 * s, R + 9 * s, i, k, J + 6 * at, x);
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

int lm_angle_shifts(const lm_model_t *md, int64_t n_cycles, const double *p, const double *R,
                    const double *v, const double *w, int64_t n, const int64_t *cycle,
                    const double *dt, const int64_t *pd_index, const int64_t *col, double *out)
{
    if (!model_ok(md) || n_cycles < 0 || n < 0)
        return LM_EARG;
    for (int64_t s = 0; s < n; s++) {
        const int64_t c = cycle[s], i = pd_index[s], k = col[s];
        if (c < 0 || c >= n_cycles || i < 0 || i >= md->n_pd || k < 0 || k >= md->n_col)
            return LM_EINDEX;
        const double *pc = p + 3 * c, *vc = v + 3 * c, *wc = w + 3 * c, t = dt[s];
        /* the constant-velocity pose at the angle's own time */
        const double pt[3] = {pc[0] + vc[0] * t, pc[1] + vc[1] * t, pc[2] + vc[2] * t};
        const double phi[3] = {wc[0] * t, wc[1] * t, wc[2] * t};
        double Rt[9], q[3], x[3];
        exp_times(phi, R + 9 * c, Rt);
        world_point(md, pt, Rt, i, q, x);
        const double at_t = rotor_angle(md, x, k, NULL);
        world_point(md, pc, R + 9 * c, i, q, x);
        out[s] = at_t - rotor_angle(md, x, k, NULL);
    }
    return LM_OK;
}

/* ---- the consistency test's error propagation (estimator/consistency.py) ---- */

/* Eigen-decomposition of the symmetric n x n a (row-major; destroyed, its diagonal ends as
 * the eigenvalues) by cyclic Jacobi rotations, v (n x n) the eigenvectors as columns.  Each
 * rotation zeroes one off-diagonal pair (Golub & Van Loan, Matrix Computations, sym.schur2);
 * the sweeps stop when one rotates nothing, every off-diagonal below the rounding of its
 * diagonal pair, or after JACOBI_SWEEPS (a NaN never converges; a 6x6 takes ~6 sweeps).
 * v NULL: the eigenvalues only. */
#define JACOBI_SWEEPS 60
static void jacobi_eigen(int n, double *a, double *v)
{
    if (v)
        for (int r = 0; r < n; r++)
            for (int c = 0; c < n; c++)
                v[n * r + c] = r == c ? 1.0 : 0.0;
    for (int sweep = 0; sweep < JACOBI_SWEEPS; sweep++) {
        int rotated = 0;
        for (int p = 0; p < n - 1; p++) {
            for (int q = p + 1; q < n; q++) {
                const double apq = a[n * p + q], app = a[n * p + p], aqq = a[n * q + q];
                if (apq == 0.0 || fabs(apq) <= 0.5 * DBL_EPSILON * sqrt(fabs(app) * fabs(aqq)))
                    continue;
                rotated = 1;
                const double tau = (aqq - app) / (2.0 * apq);
                /* the smaller root of t^2 + 2 tau t - 1 (1 / (2 tau) where tau^2 would
                 * overflow) */
                const double at = fabs(tau);
                const double t = (tau >= 0.0 ? 1.0 : -1.0)
                    / (at < 1e150 ? at + sqrt(1.0 + tau * tau) : 2.0 * at);
                const double c = 1.0 / sqrt(1.0 + t * t), s = t * c;
                a[n * p + p] = app - t * apq;
                a[n * q + q] = aqq + t * apq;
                a[n * p + q] = a[n * q + p] = 0.0;   /* also when tau overflowed (t = 0) */
                for (int r = 0; r < n; r++) {
                    if (r != p && r != q) {
                        const double arp = a[n * r + p], arq = a[n * r + q];
                        a[n * r + p] = a[n * p + r] = c * arp - s * arq;
                        a[n * r + q] = a[n * q + r] = s * arp + c * arq;
                    }
                    if (v) {
                        const double vrp = v[n * r + p], vrq = v[n * r + q];
                        v[n * r + p] = c * vrp - s * vrq;
                        v[n * r + q] = s * vrp + c * vrq;
                    }
                }
            }
        }
        if (!rotated)
            break;
    }
}

int lm_scaled_singular_values(int64_t n, const double *H, const double *scale, double *sv)
{
    if (n < 0)
        return LM_EARG;
    for (int64_t s = 0; s < n; s++) {
        double a[36], e[6];
        const double *h = H + 36 * s;
        for (int r = 0; r < 6; r++)
            for (int c = 0; c < 6; c++)
                a[6 * r + c] = scale[r] * h[6 * r + c] * scale[c];
        jacobi_eigen(6, a, NULL);               /* the eigenvalues only */
        for (int r = 0; r < 6; r++)
            e[r] = a[7 * r];
        for (int r = 1; r < 6; r++)             /* insertion sort, descending */
            for (int c = r; c > 0 && e[c] > e[c - 1]; c--) {
                const double t = e[c];
                e[c] = e[c - 1];
                e[c - 1] = t;
            }
        for (int r = 0; r < 6; r++)
            sv[6 * s + r] = e[r] > 0.0 ? sqrt(e[r]) : 0.0;
    }
    return LM_OK;
}

/* The inverse of the symmetric 6x6 A (its lower triangle read) by Cholesky, A = L L^T,
 * A^-1 = L^-T L^-1; 0 unless A is positive definite with ||A||_F ||A^-1||_F at most
 * CHOL_MAX_COND, a bound on its 2-norm condition number. */
#define CHOL_MAX_COND 1e10
static int inverse_spd6(const double A[36], double Ai[36])
{
    double L[36] = {0}, Li[36] = {0}, a2 = 0.0, i2 = 0.0;
    for (int r = 0; r < 6; r++)
        for (int c = 0; c <= r; c++) {
            double s = A[6 * r + c];
            a2 += (r == c ? 1.0 : 2.0) * s * s;
            for (int k = 0; k < c; k++)
                s -= L[6 * r + k] * L[6 * c + k];
            if (r == c) {
                if (!(s > 0.0))
                    return 0;
                L[7 * r] = sqrt(s);
            } else {
                L[6 * r + c] = s / L[7 * c];
            }
        }
    for (int c = 0; c < 6; c++) {            /* L^-1, column by column */
        Li[7 * c] = 1.0 / L[7 * c];
        for (int r = c + 1; r < 6; r++) {
            double s = 0.0;
            for (int k = c; k < r; k++)
                s -= L[6 * r + k] * Li[6 * k + c];
            Li[6 * r + c] = s / L[7 * r];
        }
    }
    for (int r = 0; r < 6; r++)
        for (int c = 0; c <= r; c++) {
            double s = 0.0;
            for (int k = r; k < 6; k++)
                s += Li[6 * k + r] * Li[6 * k + c];
            Ai[6 * r + c] = Ai[6 * c + r] = s;
            i2 += (r == c ? 1.0 : 2.0) * s * s;
        }
    return sqrt(a2) * sqrt(i2) <= CHOL_MAX_COND;
}

/* numpy.linalg.pinv(A, hermitian=True) of the symmetric 6x6 A (its lower triangle read, as
 * LAPACK's eigh reads it): the eigenvalues at most PINV_RCOND of the largest in magnitude
 * dropped, the rest inverted.  A positive definite A whose condition number is at most
 * CHOL_MAX_COND has no eigenvalue near that cut (eigh's are exact to ~1e-16 of the largest):
 * its inverse, by Cholesky (~10x faster than the eigen-decomposition); any other, the
 * eigen-decomposition. */
#define PINV_RCOND 1e-15
static void pinv_sym6(const double A[36], double Ai[36])
{
    if (inverse_spd6(A, Ai))
        return;
    double a[36], v[36];
    for (int r = 0; r < 6; r++)
        for (int c = 0; c <= r; c++)
            a[6 * r + c] = a[6 * c + r] = A[6 * r + c];
    jacobi_eigen(6, a, v);
    double big = 0.0;
    for (int k = 0; k < 6; k++)
        big = fmax(big, fabs(a[7 * k]));
    const double cutoff = PINV_RCOND * big;
    memset(Ai, 0, 36 * sizeof *Ai);
    for (int k = 0; k < 6; k++) {
        const double w = a[7 * k];
        if (!(fabs(w) > cutoff))
            continue;
        for (int r = 0; r < 6; r++)
            for (int c = 0; c < 6; c++)
                Ai[6 * r + c] += v[6 * r + k] * v[6 * c + k] / w;
    }
}

/* out = X Y for 6x6 X, Y (each element summed over k in order; the loop over c innermost,
 * where the compiler can use vector registers without reordering a sum) */
static void mul6(const double X[36], const double Y[36], double out[36])
{
    for (int r = 0; r < 6; r++) {
        double o[6] = {0};
        for (int k = 0; k < 6; k++)
            for (int c = 0; c < 6; c++)
                o[c] += X[6 * r + k] * Y[6 * k + c];
        memcpy(out + 6 * r, o, sizeof o);
    }
}

/* The error sources' columns J^T e (6 each, contiguous) into the sums of consistency_numpy:
 * per column x = A^-1 J^T e / sa2, XX += x x^T (upper triangle), tr_xb += x . J^T e (and
 * tr(X^T G X) = tr(G XX) after the last).  A column enters as x (the square-root form), never
 * as (J^T e)(J^T e)^T: A^-1 B B^T A^-1 would lose to cancellation what A^-1 B keeps (1e-9
 * against 1e-12 at condition 4e3, measured against a 40-digit evaluation). */
static void add_sources(const double *cols, int64_t n_cols, const double Ai[36], double sa2,
                        double XX[36], double *tr_xb)
{
    double As[36];                  /* A^-1 / sa2 (symmetric: its row k is its column k) */
    for (int a = 0; a < 36; a++)
        As[a] = Ai[a] / sa2;
    for (int64_t q = 0; q < n_cols; q++) {
        const double *e = cols + 6 * q;
        if (e[0] == 0.0 && e[1] == 0.0 && e[2] == 0.0 && e[3] == 0.0 && e[4] == 0.0
            && e[5] == 0.0)
            continue;               /* an unseen photodiode's, a rotor without offset's */
        double x[6] = {0};
        for (int k = 0; k < 6; k++)
            for (int a = 0; a < 6; a++)
                x[a] += As[6 * k + a] * e[k];
        for (int a = 0; a < 6; a++) {
            *tr_xb += x[a] * e[a];
            for (int b = a; b < 6; b++)
                XX[6 * a + b] += x[a] * x[b];
        }
    }
}

/* sqrt of the largest eigenvalue of the symmetric part of cov's orientation block (clipped at
 * 0); NaN where the block is not finite (the caller's reference decides those). */
static double rotation_sd(const double cov[36])
{
    double a[9], v[9];
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++) {
            const double x = 0.5 * (cov[6 * (3 + r) + 3 + c] + cov[6 * (3 + c) + 3 + r]);
            if (!isfinite(x))
                return NAN;
            a[3 * r + c] = x;
        }
    jacobi_eigen(3, a, v);
    const double top = fmax(fmax(a[0], a[4]), a[8]);
    return sqrt(top > 0.0 ? top : 0.0);
}

/* One fit's expected rms residual, covariance and orientation sd from G = sum j j^T (its
 * upper triangle; scaled by 1 / sa2 here), the prior's whitened hessian (NULL: none), the
 * angle count, the sources' columns J^T e and |E|^2 (lm_consistency_batch). */
static void finish_fit(double G[36], const double *prior, int64_t n_present, double sa2,
                       const double *cols, int64_t n_cols, double e2, double *expected,
                       double *cf, double *rot_sd)
{
    for (int a = 0; a < 6; a++)
        for (int b = a; b < 6; b++) {
            G[6 * a + b] /= sa2;
            G[6 * b + a] = G[6 * a + b];
        }
    double A[36], Ai[36], AG[36], XX[36] = {0};
    for (int a = 0; a < 36; a++)
        A[a] = G[a] + (prior ? prior[a] : 0.0);
    pinv_sym6(A, Ai);
    double tr_xb = 0.0, tr_xgx = 0.0;
    add_sources(cols, n_cols, Ai, sa2, XX, &tr_xb);
    for (int a = 0; a < 6; a++)
        for (int b = a; b < 6; b++)
            tr_xgx += (a == b ? 1.0 : 2.0) * G[6 * a + b] * XX[6 * a + b];
    mul6(Ai, G, AG);
    double tr_ag = 0.0, tr_agag = 0.0;
    for (int a = 0; a < 6; a++) {
        tr_ag += AG[7 * a];
        for (int b = 0; b < 6; b++)
            tr_agag += AG[6 * a + b] * AG[6 * b + a];
    }
    /* E|r|^2 of the residual r = M e (M = I - J J+): the noise's and the sources' */
    const double trmm = (double)n_present - 2.0 * tr_ag + tr_agag;
    const double me2 = e2 - 2.0 * tr_xb + sa2 * tr_xgx;
    double exp2 = sa2 * trmm + me2;
    if (exp2 < 0.0)             /* (a NaN stays NaN, as numpy.maximum keeps it) */
        exp2 = 0.0;
    *expected = sqrt(exp2 / (double)(n_present > 0 ? n_present : 1));
    /* covariance A^-1 G A^-1 + X X^T */
    mul6(AG, Ai, cf);
    for (int a = 0; a < 6; a++)
        for (int b = 0; b < 6; b++)
            cf[6 * a + b] += XX[b >= a ? 6 * a + b : 6 * b + a];
    if (rot_sd)
        *rot_sd = rotation_sd(cf);
}

int lm_consistency_from_normal(int64_t n, const double *H, double scale,
                               const double *prior_hessian, const int64_t *n_present,
                               double sa2, double *expected, double *cov, double *rot_sd)
{
    if (n < 0 || !(sa2 > 0.0))
        return LM_EARG;
    for (int64_t f = 0; f < n; f++) {
        double G[36];
        for (int a = 0; a < 36; a++)
            G[a] = H[36 * f + a] * scale;
        finish_fit(G, prior_hessian ? prior_hessian + 36 * f : NULL, n_present[f], sa2, NULL, 0,
                   0.0, expected + f, cov + 36 * f, rot_sd ? rot_sd + f : NULL);
    }
    return LM_OK;
}

/* One present angle's part of lm_consistency_batch: its Jacobian row j (d angle / d[p, phi];
 * its first 3 are d angle / d point) at world point x, added to G = sum j j^T, to each
 * declared source's column J^T e and to |E|^2 (e2).  A station with no declared error adds
 * nothing (its columns stay 0, as the reference's). */
static void consistency_row(const lm_model_t *md, const lm_errors_t *er, const double *Rf,
                            int64_t i, int64_t k, const double j[6], const double x[3],
                            int64_t at_pd, int64_t at_rotor, double G[36], double *cols,
                            double *e2)
{
    const int64_t s = k / 2;
    const double *t = md->centre + 3 * k, *g = j;
    const double spd = er->pd_pos_sd, *off = er->rotor_offset_sd;
    for (int a = 0; a < 6; a++)
        for (int b = a; b < 6; b++)
            G[6 * a + b] += j[a] * j[b];
    const double sp = er->station_pos_sd[s], so = er->station_rot_sd[s];
    if (sp != 0.0 || so != 0.0) {
        /* the station moved by e (world) moves the point by -e in its frame; rotated by
         * dphi, the angle moves by (g x v) . dphi */
        const double v0 = x[0] - t[0], v1 = x[1] - t[1], v2 = x[2] - t[2];
        double es[6];
        es[0] = -sp * g[0];
        es[1] = -sp * g[1];
        es[2] = -sp * g[2];
        es[3] = so * (g[1] * v2 - g[2] * v1);
        es[4] = so * (g[2] * v0 - g[0] * v2);
        es[5] = so * (g[0] * v1 - g[1] * v0);
        for (int b = 0; b < 6; b++) {
            double *col = cols + 6 * (6 * s + b);
            for (int a = 0; a < 6; a++)
                col[a] += j[a] * es[b];
            *e2 += es[b] * es[b];
        }
    }
    if (spd > 0.0) {            /* the photodiode moved in the node frame */
        for (int c = 0; c < 3; c++) {
            const double eb = spd * (g[0] * Rf[c] + g[1] * Rf[3 + c] + g[2] * Rf[6 + c]);
            double *col = cols + 6 * (at_pd + 3 * i + c);
            for (int a = 0; a < 6; a++)
                col[a] += j[a] * eb;
            *e2 += eb * eb;
        }
    }
    if (off) {
        double *col = cols + 6 * (at_rotor + k);
        for (int a = 0; a < 6; a++)
            col[a] += j[a] * off[k];
        *e2 += off[k] * off[k];
    }
}

/* Per fit, in one pass over its angles: the data Jacobian row j (the same angle_row as the
 * LM), G = sum j j^T / sa2, |E|^2 and each error source's columns J^T e (e: the angles' error
 * from one source at unit variance): a station's pose (6, its own angles), a photodiode's
 * position (3, its own angles), a rotor's offset (1); then A = G + prior, its pseudo-inverse,
 * and the sums of consistency_numpy column by column (add_sources).  Work space: the columns
 * of one fit. */
int lm_consistency_batch(const lm_model_t *md, const lm_errors_t *er, int64_t n,
                         const double *p, const double *R, const uint8_t *mask,
                         const double *prior_hessian, double *expected, double *cov,
                         double *rot_sd)
{
    if (!model_ok(md) || !er || n < 0 || md->n_col % 2 != 0 || !(er->angle_var > 0.0)
        || !er->station_pos_sd || !er->station_rot_sd)
        return LM_EARG;
    const int64_t P = md->n_pd, K = md->n_col, S = K / 2, M = P * K;
    const double sa2 = er->angle_var, spd = er->pd_pos_sd;
    const double *off = er->rotor_offset_sd;
    /* the columns: station s's 6 at 6 s, photodiode i's 3 at 6 S + 3 i, rotor k's at
     * 6 S + 3 P + k; those of sources not declared are left out */
    const int64_t at_pd = 6 * S, at_rotor = at_pd + (spd > 0.0 ? 3 * P : 0);
    const int64_t n_cols = at_rotor + (off ? K : 0);
    double *cols = malloc((size_t)(6 * n_cols) * sizeof *cols);
    if (!cols)
        return LM_ENOMEM;
    for (int64_t f = 0; f < n; f++) {
        const double *pf = p + 3 * f, *Rf = R + 9 * f;
        const uint8_t *mk = mask + f * M;
        double G[36] = {0}, e2 = 0.0;
        int64_t n_present = 0;
        memset(cols, 0, (size_t)(6 * n_cols) * sizeof *cols);
        for (int64_t i = 0; i < P; i++) {
            for (int64_t k = 0; k < K; k++) {
                if (!mk[i * K + k])
                    continue;
                double jj[2][6], f[2], x[3];
                int m = 1;                     /* both rotors of a station: one world point */
                if (k % 2 == 0 && mk[i * K + k + 1]) {
                    angle_row_pair(md, pf, Rf, i, k, f, jj[0], jj[1]);
                    double q[3];
                    world_point(md, pf, Rf, i, q, x);
                    m = 2;
                } else {
                    angle_row(md, pf, Rf, i, k, jj[0], x);
                }
                for (int e_ = 0; e_ < m; e_++)
                    consistency_row(md, er, Rf, i, k + e_, jj[e_], x, at_pd, at_rotor, G,
                                    cols, &e2);
                n_present += m;
                k += m - 1;
            }
        }
        finish_fit(G, prior_hessian ? prior_hessian + 36 * f : NULL, n_present, sa2, cols,
                   n_cols, e2, expected + f, cov + 36 * f, rot_sd ? rot_sd + f : NULL);
    }
    free(cols);
    return LM_OK;
}

/* ---- the triangulation start (estimator/initial.py triangulation_starts) ---- */

/* Photodiode point x from its angles ang (K,) (NaN: missing), each plus corr[k] unless corr is
 * NULL: the least-squares point on the ideal sweep planes n . x = n . centre, n = -sin(theta)
 * A_k[0] + cos(theta) A_k[1] (the plane through the rotor centre containing the rotor's axis
 * c and the direction at theta), by the 3x3 normal equations solved in their eigenvectors.
 * 0 (x untouched) unless at least 3 planes whose normals span 3D (smallest eigenvalue of
 * N^T N at least rank_rtol^2 of the largest: the singular values' ratio, squared). */
static int triangulate_photodiode(const lm_model_t *md, const double *ang, const double *corr,
                                  double rank_rtol, double x[3])
{
    double ata[9] = {0}, atd[3] = {0};
    int64_t count = 0;
    for (int64_t k = 0; k < md->n_col; k++) {
        if (isnan(ang[k]))
            continue;
        const double th = corr ? ang[k] + corr[k] : ang[k];
        const double *A = md->A + 9 * k, *t = md->centre + 3 * k;
        const double sn = sin(th), cs = cos(th);
        const double nv[3] = {-sn * A[0] + cs * A[3], -sn * A[1] + cs * A[4],
                              -sn * A[2] + cs * A[5]};
        const double d = nv[0] * t[0] + nv[1] * t[1] + nv[2] * t[2];
        for (int a = 0; a < 3; a++) {
            atd[a] += nv[a] * d;
            for (int b = 0; b < 3; b++)
                ata[3 * a + b] += nv[a] * nv[b];
        }
        count++;
    }
    if (count < 3)
        return 0;
    double V[9];
    jacobi_eigen(3, ata, V);
    const double l0 = ata[0], l1 = ata[4], l2 = ata[8];
    const double lmin = fmin(l0, fmin(l1, l2)), lmax = fmax(l0, fmax(l1, l2));
    if (!(lmax > 0.0) || !(lmin >= rank_rtol * rank_rtol * lmax))
        return 0;
    double y[3] = {0.0, 0.0, 0.0};
    for (int j = 0; j < 3; j++) {
        const double cj = (V[j] * atd[0] + V[3 + j] * atd[1] + V[6 + j] * atd[2]) / ata[4 * j];
        for (int a = 0; a < 3; a++)
            y[a] += V[3 * a + j] * cj;
    }
    memcpy(x, y, sizeof y);
    return 1;
}

/* The rotation R minimising sum |R b_i - w_i|^2 given h = sum b_i w_i^T (centred points):
 * Horn's closed form (J. Opt. Soc. Am. A 4, 629, 1987), the unit quaternion of the largest
 * eigenvalue of a symmetric 4x4 built from h, a proper rotation by construction (Kabsch's SVD
 * with the det sign correction finds the same optimum). */
static void horn_rotation(const double h[9], double R[9])
{
    const double xx = h[0], xy = h[1], xz = h[2], yx = h[3], yy = h[4], yz = h[5],
                 zx = h[6], zy = h[7], zz = h[8];
    double N[16] = {xx + yy + zz, yz - zy, zx - xz, xy - yx,
                    yz - zy, xx - yy - zz, xy + yx, zx + xz,
                    zx - xz, xy + yx, -xx + yy - zz, yz + zy,
                    xy - yx, zx + xz, yz + zy, -xx - yy + zz};
    double V[16];
    jacobi_eigen(4, N, V);
    int best = 0;
    for (int j = 1; j < 4; j++)
        if (N[5 * j] > N[5 * best])
            best = j;
    double q0 = V[best], q1 = V[4 + best], q2 = V[8 + best], q3 = V[12 + best];
    const double inv = 1.0 / sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3);
    q0 *= inv;
    q1 *= inv;
    q2 *= inv;
    q3 *= inv;
    R[0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3;
    R[1] = 2.0 * (q1 * q2 - q0 * q3);
    R[2] = 2.0 * (q1 * q3 + q0 * q2);
    R[3] = 2.0 * (q1 * q2 + q0 * q3);
    R[4] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3;
    R[5] = 2.0 * (q2 * q3 - q0 * q1);
    R[6] = 2.0 * (q1 * q3 - q0 * q2);
    R[7] = 2.0 * (q2 * q3 + q0 * q1);
    R[8] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3;
}

/* The centroids cb, cw of the n body and world points (n, 3) where use[i] (all when use is
 * NULL), and the sums over the centred points b, w: bb = sum b b^T (unless NULL) and
 * h = sum b w^T, horn_rotation's input.  Returns the count. */
static int64_t centred_sums(int64_t n, const double *body, const double *world,
                            const uint8_t *use, double cb[3], double cw[3], double bb[9],
                            double h[9])
{
    int64_t cnt = 0;
    for (int a = 0; a < 3; a++)
        cb[a] = cw[a] = 0.0;
    for (int64_t i = 0; i < n; i++)
        if (!use || use[i]) {
            for (int a = 0; a < 3; a++) {
                cb[a] += body[3 * i + a];
                cw[a] += world[3 * i + a];
            }
            cnt++;
        }
    const double inv = 1.0 / (double)(cnt > 0 ? cnt : 1);
    for (int a = 0; a < 3; a++) {
        cb[a] *= inv;
        cw[a] *= inv;
    }
    memset(h, 0, 9 * sizeof(double));
    if (bb)
        memset(bb, 0, 9 * sizeof(double));
    for (int64_t i = 0; i < n; i++) {
        if (use && !use[i])
            continue;
        double b[3], w[3];
        for (int a = 0; a < 3; a++) {
            b[a] = body[3 * i + a] - cb[a];
            w[a] = world[3 * i + a] - cw[a];
        }
        for (int a = 0; a < 3; a++)
            for (int c = 0; c < 3; c++) {
                if (bb)
                    bb[3 * a + c] += b[a] * b[c];
                h[3 * a + c] += b[a] * w[c];
            }
    }
    return cnt;
}

/* The rigid fit world ~ p + R body from centred_sums: R by horn_rotation, p = cw - R cb. */
static void rigid_pose(const double cb[3], const double cw[3], const double h[9], double p[3],
                       double R[9])
{
    horn_rotation(h, R);
    for (int a = 0; a < 3; a++)
        p[a] = cw[a] - (R[3 * a] * cb[0] + R[3 * a + 1] * cb[1] + R[3 * a + 2] * cb[2]);
}

int lm_triangulation_starts(const lm_model_t *md, int64_t n, const double *angles,
                            int calibrated, double rank_rtol, double collinear_rtol,
                            uint8_t *ok, double *p, double *R)
{
    if (!model_ok(md) || n < 0)
        return LM_EARG;
    const int64_t P = md->n_pd, K = md->n_col;
    double *pts = malloc((size_t)(P * 3) * sizeof(double));
    double *corr = malloc((size_t)K * sizeof(double));
    uint8_t *have = malloc((size_t)P);
    if (!pts || !corr || !have) {
        free(pts);
        free(corr);
        free(have);
        return LM_ENOMEM;
    }
    for (int64_t s = 0; s < n; s++) {
        const double *ang = angles + s * P * K;
        double *ps = p + 3 * s, *Rs = R + 9 * s;
        int64_t cnt = 0;
        for (int64_t i = 0; i < P; i++) {
            double *x = pts + 3 * i;
            have[i] = (uint8_t)triangulate_photodiode(md, ang + i * K, NULL, rank_rtol, x);
            if (have[i] && calibrated) {
                /* the calibration undone once: the angles moved by (ideal - calibrated model)
                 * at the first point, triangulated again (kept only if that succeeds) */
                for (int64_t k = 0; k < K; k++) {
                    if (isnan(ang[i * K + k]))
                        continue;
                    double abc[3];
                    rotor_frame(md, x, k, abc);
                    corr[k] = atan2(abc[1], abc[0]) - rotor_angle(md, x, k, NULL);
                }
                triangulate_photodiode(md, ang + i * K, corr, rank_rtol, x);
            }
            cnt += have[i];
        }
        /* the rigid fit: centroids, the body's spread (collinear: rotation undetermined) */
        double cb[3], cw[3], bb[9], h[9];
        centred_sums(P, md->pd, pts, have, cb, cw, bb, h);
        double V[9];
        jacobi_eigen(3, bb, V);
        double sv[3] = {sqrt(fmax(bb[0], 0.0)), sqrt(fmax(bb[4], 0.0)), sqrt(fmax(bb[8], 0.0))};
        for (int a = 0; a < 2; a++)              /* descending */
            for (int c = a + 1; c < 3; c++)
                if (sv[c] > sv[a]) {
                    const double tmp = sv[a];
                    sv[a] = sv[c];
                    sv[c] = tmp;
                }
        ok[s] = (uint8_t)(cnt >= 3 && sv[1] > collinear_rtol * sv[0]);
        if (!ok[s]) {
            memset(ps, 0, 3 * sizeof(double));
            for (int a = 0; a < 9; a++)
                Rs[a] = a % 4 == 0 ? 1.0 : 0.0;
            continue;
        }
        rigid_pose(cb, cw, h, ps, Rs);
    }
    free(pts);
    free(corr);
    free(have);
    return LM_OK;
}

/* ---- the one-station start (estimator/initial.py p3p_starts) ---- */

/* numpy.minimum / maximum: a NaN in either operand is the result (fmin/fmax drop it). */
static double min_nan(double a, double b)
{
    return isnan(a) || isnan(b) ? a + b : (b < a ? b : a);
}

static double max_nan(double a, double b)
{
    return isnan(a) || isnan(b) ? a + b : (b > a ? b : a);
}

/* numpy.sign(a) != numpy.sign(b): a NaN differs from everything. */
static int sign_differs(double a, double b)
{
    if (isnan(a) || isnan(b))
        return 1;
    return (a > 0.0) - (a < 0.0) != (b > 0.0) - (b < 0.0);
}

static double dist3(const double *a, const double *b)
{
    const double d0 = a[0] - b[0], d1 = a[1] - b[1], d2 = a[2] - b[2];
    return sqrt(d0 * d0 + d1 * d1 + d2 * d2);
}

/* |(x - o) x (x - q)|, numpy.cross's product order. */
static double cross_norm(const double *x, const double *o, const double *q)
{
    const double a0 = x[0] - o[0], a1 = x[1] - o[1], a2 = x[2] - o[2];
    const double b0 = x[0] - q[0], b1 = x[1] - q[1], b2 = x[2] - q[2];
    const double c0 = a1 * b2 - a2 * b1, c1 = a2 * b0 - a0 * b2, c2 = a0 * b1 - a1 * b0;
    return sqrt(c0 * c0 + c1 * c1 + c2 * c2);
}

/* initial._pick_three for one measurement: idx the first full photodiode, the full one
 * farthest from it, the full one spanning the largest triangle with those (each the first of
 * equals, as numpy.argmax); 0 with fewer than 3 full photodiodes or a triangle whose area
 * |e01 x e02| is at most collinear_rtol |e01|^2 (collinear or coincident: the rotation about
 * their line undetermined). */
static int pick_three(const double *pd, int64_t P, const uint8_t *full, double collinear_rtol,
                      int64_t idx[3])
{
    int64_t count = 0, i0 = -1, i1 = -1, i2 = -1;
    for (int64_t i = 0; i < P; i++)
        if (full[i]) {
            count++;
            if (i0 < 0)
                i0 = i;
        }
    if (count < 3)
        return 0;
    double d01 = 0.0, area = 0.0;
    for (int64_t i = 0; i < P; i++)
        if (full[i]) {
            const double d = dist3(pd + 3 * i, pd + 3 * i0);
            if (i1 < 0 || d > d01) {
                d01 = d;
                i1 = i;
            }
        }
    for (int64_t i = 0; i < P; i++)
        if (full[i] && i != i0 && i != i1) {
            const double a = cross_norm(pd + 3 * i, pd + 3 * i0, pd + 3 * i1);
            if (i2 < 0 || a > area) {
                area = a;
                i2 = i;
            }
        }
    if (!(area > collinear_rtol * d01 * d01))
        return 0;
    idx[0] = i0;
    idx[1] = i1;
    idx[2] = i2;
    return 1;
}

/* Station st's world ray through the photodiode seen at azimuth az, elevation el, ideal
 * model: the station-frame direction (1, tan az, tan el) normalised, rotated to the world by
 * the station's rotation (A_2st^T: rotor 0's frame is the station frame). */
static void station_ray(const lm_model_t *md, int64_t st, double az, double el, double u[3])
{
    const double *A = md->A + 9 * (2 * st);
    double v[3] = {1.0, tan(az), tan(el)};
    const double nrm = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    for (int a = 0; a < 3; a++)
        v[a] /= nrm;
    for (int a = 0; a < 3; a++)
        u[a] = A[a] * v[0] + A[3 + a] * v[1] + A[6 + a] * v[2];
}

int lm_p3p_starts(const lm_model_t *md, int64_t n, const double *angles, int64_t n_grid,
                  const double *grid, double collinear_rtol, double disc_rtol,
                  int64_t capacity, int64_t *n_out,
                  int64_t *owner, double *p, double *R)
{
    if (!model_ok(md) || n < 0 || md->n_col % 2 != 0 || n_grid < 2 || !grid || capacity < 0
        || !n_out)
        return LM_EARG;
    const int64_t P = md->n_pd, K = md->n_col, S = K / 2, G = n_grid;
    /* per grid sample: s1, the two quadratics' roots r2, r3 and where both are real */
    double *work = malloc((size_t)(3 * G) * sizeof(double));
    uint8_t *full = malloc((size_t)(P + G));
    if (!work || !full) {
        free(work);
        free(full);
        return LM_ENOMEM;
    }
    double *s1 = work, *r2 = s1 + G, *r3 = r2 + G;
    uint8_t *valid = full + P;
    int64_t m = 0;
    for (int64_t f = 0; f < n; f++) {
        const double *ang = angles + f * P * K;
        /* the station seeing the most photodiodes with both angles (the first of equals) */
        int64_t st = 0, most = -1;
        for (int64_t s = 0; s < S; s++) {
            int64_t c = 0;
            for (int64_t i = 0; i < P; i++)
                c += !isnan(ang[i * K + 2 * s]) && !isnan(ang[i * K + 2 * s + 1]);
            if (c > most) {
                most = c;
                st = s;
            }
        }
        for (int64_t i = 0; i < P; i++)
            full[i] = (uint8_t)(!isnan(ang[i * K + 2 * st]) && !isnan(ang[i * K + 2 * st + 1]));
        int64_t idx[3];
        if (!pick_three(md->pd, P, full, collinear_rtol, idx))
            continue;
        double u[3][3], b[9];
        for (int j = 0; j < 3; j++) {
            const double *aj = ang + idx[j] * K + 2 * st;
            station_ray(md, st, aj[0], aj[1], u[j]);
            memcpy(b + 3 * j, md->pd + 3 * idx[j], 3 * sizeof(double));
        }
        const double d12 = dist3(b, b + 3), d13 = dist3(b, b + 6), d23 = dist3(b + 3, b + 6);
        const double c12 = u[0][0] * u[1][0] + u[0][1] * u[1][1] + u[0][2] * u[1][2];
        const double c13 = u[0][0] * u[2][0] + u[0][1] * u[2][1] + u[0][2] * u[2][2];
        /* 1 - cos(u2, u3) as |u2 - u3|^2 / 2 (1 - u2.u3 would cancel the digits the
         * near-tangent roots depend on) */
        const double e0 = u[1][0] - u[2][0], e1 = u[1][1] - u[2][1], e2 = u[1][2] - u[2][2];
        const double q23 = 0.5 * (e0 * e0 + e1 * e1 + e2 * e2);
        const double sin12 = sqrt(max_nan(1.0 - c12 * c12, 1e-30));
        const double sin13 = sqrt(max_nan(1.0 - c13 * c13, 1e-30));
        const double s_max = min_nan(min_nan(d12 / sin12, d13 / sin13), 100.0);
        /* the first photodiode at depth s1 on its ray: the second and third at their body
         * distances on theirs where the law of cosines has real roots s1 c +- r */
        for (int64_t g = 0; g < G; g++) {
            s1[g] = s_max * grid[g];
            const double e2 = s1[g] * sin12, e3 = s1[g] * sin13;
            const double disc2 = d12 * d12 - e2 * e2, disc3 = d13 * d13 - e3 * e3;
            /* within rounding of 0 (the last sample, by construction): 0, real */
            const double tol2 = disc_rtol * (d12 * d12), tol3 = disc_rtol * (d13 * d13);
            r2[g] = disc2 > tol2 ? sqrt(disc2) : 0.0;
            r3[g] = disc3 > tol3 ? sqrt(disc3) : 0.0;
            valid[g] = (uint8_t)(disc2 >= -tol2 && disc3 >= -tol3);
        }
        const double *t = md->centre + 3 * (2 * st);
        for (int br = 0; br < 4; br++) {      /* (+, +), (+, -), (-, +), (-, -) as numpy */
            const double sg2 = br < 2 ? 1.0 : -1.0, sg3 = br % 2 == 0 ? 1.0 : -1.0;
            double s2p = 0.0, s3p = 0.0, fp = 0.0;
            int okp = 0;
            for (int64_t g = 0; g < G; g++) {
                const double s2 = s1[g] * c12 + sg2 * r2[g], s3 = s1[g] * c13 + sg3 * r3[g];
                /* |s2 u2 - s3 u3| - d23 (unit rays: the law of cosines) */
                const double ds = s2 - s3;
                const double fg = sqrt(max_nan(ds * ds + 2.0 * s2 * s3 * q23, 0.0)) - d23;
                const int ok = valid[g] && s2 > 0.0 && s3 > 0.0;
                if (okp && ok && sign_differs(fp, fg)) {
                    if (m < capacity) {  /* the root by linear interpolation, then the fit */
                        const double w = fp / (fp - fg);
                        const double depth[3] = {s1[g - 1] + w * (s1[g] - s1[g - 1]),
                                                 s2p + w * (s2 - s2p), s3p + w * (s3 - s3p)};
                        double world[9], cb[3], cw[3], h[9];
                        for (int j = 0; j < 3; j++)
                            for (int a = 0; a < 3; a++)
                                world[3 * j + a] = t[a] + depth[j] * u[j][a];
                        centred_sums(3, b, world, NULL, cb, cw, NULL, h);
                        rigid_pose(cb, cw, h, p + 3 * m, R + 9 * m);
                        owner[m] = f;
                    }
                    m++;
                }
                s2p = s2;
                s3p = s3;
                fp = fg;
                okp = ok;
            }
        }
    }
    *n_out = m;
    free(work);
    free(full);
    return LM_OK;
}
