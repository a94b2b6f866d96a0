/* The batched Levenberg-Marquardt of the pose estimator, in C11 (host code).
 *
 * The same algorithm as estimator/lm.py's solve_lm_batch_numpy (the reference it is tested
 * equal to: tests/test_lm_core.py) on the fused calibrated Lighthouse V1 model of
 * estimator/model.py MeasurementModel._fused (lighthouse/geometry.py measured_angles: phase,
 * tilt, curve, gibmag/gibphase; the tilt term's argument clipped to [-1, 1] near the rotor
 * axes), with the prior of estimator/prior.py Prior.residuals_batch.
 *
 * Built by setup.py as estimator/_lmcore*.so and opened with ctypes by estimator/lm_core.py.
 * Arrays in, arrays out: one call per batch of poses.  Every array is C-contiguous float64
 * (int64 for indices, uint8 for masks).  Any photodiode and station count: work space is
 * sized per call from the model.
 */
#ifndef LM_CORE_H
#define LM_CORE_H

#include <stddef.h>
#include <stdint.h>

#define LM_CORE_VERSION 7

/* Return codes */
#define LM_OK 0
#define LM_ENOMEM (-1)     /* work space could not be allocated */
#define LM_EINDEX (-2)     /* a photodiode or rotor column index out of range */
#define LM_EARG (-3)       /* an empty model or a bad size */

/* The model's per-rotor constants.  Rotor column k = 2 station + rotor, K = 2 S columns. */
typedef struct {
    int64_t n_pd;            /* P photodiodes */
    int64_t n_col;           /* K rotor columns */
    const double *pd;        /* (P, 3) photodiode positions, node frame */
    const double *A;         /* (K, 3, 3) world -> rotor (a, b, c) frame */
    const double *centre;    /* (K, 3) rotor centre (its station's position), world */
    const double *phase;     /* (K,) calibration: phase */
    const double *tan_tilt;  /* (K,) tan(tilt) */
    const double *curve;     /* (K,) the fused model's signed curve coefficient */
    const double *gibmag;    /* (K,) */
    const double *gibphase;  /* (K,) */
} lm_model_t;

/* Prior.residuals_batch's terms, whitened. */
typedef struct {
    double up_cone;          /* upright cone half-angle, rad; < 0: no upright term */
    double up_width;         /* rad: one "sigma" beyond the cone */
    double pos_mean[3];      /* m */
    double pos_sigma;        /* m; <= 0: no position term */
} lm_prior_t;

/* lm.py's stopping rules (MAX_ITER, STEP_TOL, lam0, PRED_RTOL, COST_RTOL, FLOOR_STEP). */
typedef struct {
    int64_t max_iter;
    double step_tol;
    double lam0;
    double pred_rtol;
    double cost_rtol;
    double floor_step;
    double gn_lambda;      /* lambda at most this, prediction below cost_rtol: the last step */
} lm_options_t;

/* estimator/consistency.py DeclaredErrors, for the model's S stations and K = 2 S rotors. */
typedef struct {
    double angle_var;               /* angle noise variance, rad^2 (> 0) */
    const double *station_pos_sd;   /* (S,) station position sigma, m */
    const double *station_rot_sd;   /* (S,) station orientation sigma, rad */
    double pd_pos_sd;               /* photodiode placement sigma, m; 0: no such columns */
    const double *rotor_offset_sd;  /* (K,) an offset each rotor's angles share, rad; NULL: none */
} lm_errors_t;

/* sizeof of the structs above (which: 0 model, 1 prior, 2 options, 4 errors) and, 3,
 * LM_CORE_VERSION:
 * the ctypes mirrors are checked against these at load. */
size_t lm_sizeof(unsigned which);

/* solve_lm_batch for N measurements.  m, w (N, M), M = P K: angles (row i K + k: photodiode i,
 * column k) and weights (1/sigma; 0 where the angle is missing, m there is ignored).
 * p (N, 3) and R (N, 3, 3): the starts in, the solutions out (R orthonormalised).
 * Out: cost (N,) 0.5 |r|^2, iters (N,), converged (N,) 0/1, rms (N,) the data rms residual in
 * units of 1/w at the solution before orthonormalisation; unless NULL, data_cost (N,) and
 * data_H (N, 6, 6) there: lm_data_normal_batch's cost and H of the data rows, from the
 * solver's last Jacobian (the final checks need no new evaluation).  Returns LM_OK or an
 * error code. */
int lm_solve_batch(const lm_model_t *model, const lm_prior_t *prior, const lm_options_t *opt,
                   int64_t n, const double *m, const double *w, double *p, double *R,
                   double *cost, int64_t *iters, uint8_t *converged, double *rms,
                   double *data_cost, double *data_H);

/* The data part of the posterior at N poses (no prior), m, w as lm_solve_batch: cost (N,)
 * 0.5 |r|^2 of the whitened data rows, rms (N,) their rms residual in units of 1/w, and
 * H (N, 6, 6) = J^T J of those rows (the Gauss-Newton normal matrix: what the rank test and
 * the Laplace width read). */
int lm_data_normal_batch(const lm_model_t *model, int64_t n, const double *m, const double *w,
                         const double *p, const double *R, double *cost, double *rms,
                         double *H);

/* api.scaled_singular_values_batch for N normal matrices H (N, 6, 6): sv (N, 6) the square
 * roots of the eigenvalues of D H D, D = diag(scale), descending, negative rounding as 0
 * (Jacobi, as numpy's eigvalsh to ~eps of the largest). */
int lm_scaled_singular_values(int64_t n, const double *H, const double *scale, double *sv);

/* estimator/batch.py plausible_batch for N poses: out[s] = 1 where every photodiode seen by
 * a station (seen (N, P, S) nonzero) is in front of it (station-frame x > 0), nearer than
 * max_range and facing it (its world normal R normals[i] towards the station), else 0. */
int lm_plausible_batch(const lm_model_t *model, int64_t n, const double *p, const double *R,
                       const uint8_t *seen, const double *normals, double max_range,
                       uint8_t *out);

/* MeasurementModel.predict_with_jacobian for N poses where mask (N, M) is nonzero:
 * C (N, M) angles and J (N, M, 6) d angle / d[position, phi_world]; 0 elsewhere. */
int lm_predict_with_jacobian_batch(const lm_model_t *model, int64_t n, const double *p,
                                   const double *R, const uint8_t *mask, double *C, double *J);

/* One angle per pose: out[i] = C(p[i], R[i]) at photodiode pd_index[i], rotor column
 * col[i].  Returns LM_EINDEX (nothing written past the bad row) on an index out of range. */
int lm_predict_rows(const lm_model_t *model, int64_t n, const double *p, const double *R,
                    const int64_t *pd_index, const int64_t *col, double *out);

/* estimator/intracycle.py angle_shifts for n angles of n_cycles cycles: out[s] = C at the
 * constant-velocity pose (p_c + v_c dt[s], exp([w_c dt[s]]x) R_c) minus C at (p_c, R_c), c =
 * cycle[s], both at photodiode pd_index[s], rotor column col[s].  p, v, w (n_cycles, 3), R
 * (n_cycles, 3, 3).  Returns LM_EINDEX (nothing written past the bad row) on an index out of
 * range. */
int lm_angle_shifts(const lm_model_t *model, int64_t n_cycles, const double *p, const double *R,
                    const double *v, const double *w, int64_t n, const int64_t *cycle,
                    const double *dt, const int64_t *pd_index, const int64_t *col, double *out);

/* consistency.consistency_numpy for N fits at (p, R) with the angles where mask (N, M) is
 * nonzero: the expected rms residual (N,) and the pose covariance cov (N, 6, 6) the declared
 * errors give, with the whitened prior Hessian prior_hessian (N, 6, 6) added to the
 * information where not NULL.  The inverse is the pseudo-inverse numpy.linalg.pinv(
 * hermitian=True) takes (eigenvalues at most 1e-15 of the largest in magnitude dropped).
 * rot_sd (N,), unless NULL: sqrt of the largest eigenvalue of cov's orientation block (rad). */
int lm_consistency_batch(const lm_model_t *model, const lm_errors_t *errors, int64_t n,
                         const double *p, const double *R, const uint8_t *mask,
                         const double *prior_hessian, double *expected, double *cov,
                         double *rot_sd);

/* lm_consistency_batch where the declared errors are the angle noise alone (no station,
 * photodiode or rotor source): from each fit's data normal matrix H (N, 6, 6), G = scale H
 * (scale: what makes it sum j j^T, the likelihood's sigma^2 for lm_solve_batch's whitened
 * rows) and its angle count n_present (N,); no row is evaluated again. */
int lm_consistency_from_normal(int64_t n, const double *H, double scale,
                               const double *prior_hessian, const int64_t *n_present,
                               double sa2, double *expected, double *cov, double *rot_sd);

/* initial.triangulation_starts_numpy for N measurements of angles (N, M) (NaN: missing; row
 * i K + k as lm_solve_batch's m): each photodiode on its ideal sweep planes by least squares
 * where at least 3 planes' normals span 3D (their singular values' ratio at least rank_rtol),
 * with calibrated, once more with the angles corrected by (ideal - calibrated model) at the
 * first point; then, where at least 3 photodiodes are triangulated and the body points'
 * second singular value exceeds collinear_rtol of the first, ok[s] = 1 and the rigid fit p
 * (N, 3), R (N, 3, 3) with world ~ p + R body; elsewhere ok[s] = 0, p = 0, R = I. */
int lm_triangulation_starts(const lm_model_t *model, int64_t n, const double *angles,
                            int calibrated, double rank_rtol, double collinear_rtol,
                            uint8_t *ok, double *p, double *R);

/* initial.p3p_starts_numpy for N measurements of angles (N, M) as lm_triangulation_starts's:
 * for each, the station seeing the most photodiodes with both angles, 3 of them spanning the
 * largest body triangle (none if fewer than 3, or collinear within collinear_rtol), their
 * ideal-model rays, the first one's depth scanned over s_max grid[g] (grid (n_grid,) in
 * (0, 1], ascending) for sign changes of the third distance's error on each of the 4 branches
 * of the other two depths (a discriminant within disc_rtol d^2 of 0 is 0), each root by linear interpolation and its rigid fit.  Writes the
 * first `capacity` solutions in numpy's order (measurement, then branch, then depth): owner
 * (capacity,), p (capacity, 3), R (capacity, 3, 3); *n_out the number found (more than
 * capacity: call again with that capacity). */
int lm_p3p_starts(const lm_model_t *model, int64_t n, const double *angles, int64_t n_grid,
                  const double *grid, double collinear_rtol, double disc_rtol,
                  int64_t capacity, int64_t *n_out,
                  int64_t *owner, double *p, double *R);

#endif
