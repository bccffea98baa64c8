/* Deskew and filters: the rolling shutter's corners carried to the middle row's instant
 * (vision/shutter.py), the reference's filter step (vision/reference.py), a track's turn
 * (vision/motion.py), and the noise algebra of vision/uncertainty.py. Small fixed-size arithmetic
 * each, whose numpy wrappers cost 10-40 times the work. */
#include "kernels.h"

static void rotation_log(const double *R, double *w)
{
    /* the rotation vector of R (cv2.Rodrigues' inverse direction) */
    double c = 0.5 * (R[0] + R[4] + R[8] - 1.0);
    double v[3] = {0.5 * (R[7] - R[5]), 0.5 * (R[2] - R[6]), 0.5 * (R[3] - R[1])};  /* sin(th) axis */
    double s = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    c = c > 1.0 ? 1.0 : (c < -1.0 ? -1.0 : c);
    double th = atan2(s, c);
    if (s > 1e-7) {
        for (int i = 0; i < 3; i++) w[i] = v[i] * (th / s);
        return;
    }
    if (c > 0.0) {  /* near the identity: th ~ s */
        for (int i = 0; i < 3; i++) w[i] = v[i];
        return;
    }
    /* near a half turn: the axis from (R + I) / 2 = axis axisᵀ, its largest column */
    int j = R[0] >= R[4] && R[0] >= R[8] ? 0 : (R[4] >= R[8] ? 1 : 2);
    double a[3];
    for (int i = 0; i < 3; i++) a[i] = 0.5 * (R[3 * i + j] + (i == j));
    double n = sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
    for (int i = 0; i < 3; i++) w[i] = a[i] / n * th;
}

static void alpha_beta(double index, double *alpha, double *beta)
{
    /* reference._alpha_beta: a constant-velocity Kalman filter's steady-state gains (Kalata) */
    double r = (4.0 + index - sqrt(8.0 * index + index * index)) / 4.0;
    *alpha = 1.0 - r * r;
    *beta = 2.0 * (2.0 - *alpha) - 4.0 * sqrt(1.0 - *alpha);
}

static int psd_part(const double *M, double *out)
{
    /* reference._psd_part: the positive semi-definite part of the symmetric part of a 3x3 matrix
     * (negative eigenvalues set to 0), by Jacobi rotations; 0 when it is zero (M negative semi-definite) */
    double A[9], V[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            A[3 * r + c] = 0.5 * (M[3 * r + c] + M[3 * c + r]);
    for (int sweep = 0; sweep < 30; sweep++) {
        double off = A[1] * A[1] + A[2] * A[2] + A[5] * A[5];
        if (off < 1e-30 * (A[0] * A[0] + A[4] * A[4] + A[8] * A[8]) || off == 0.0)
            break;
        for (int p = 0; p < 2; p++)
            for (int q = p + 1; q < 3; q++) {
                double apq = A[3 * p + q];
                if (apq == 0.0) continue;
                double theta = (A[3 * q + q] - A[3 * p + p]) / (2.0 * apq);
                double t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
                for (int k = 0; k < 3; k++) {  /* A <- Jᵀ A J */
                    double akp = A[3 * k + p], akq = A[3 * k + q];
                    A[3 * k + p] = c * akp - s * akq;
                    A[3 * k + q] = s * akp + c * akq;
                }
                for (int k = 0; k < 3; k++) {
                    double apk = A[3 * p + k], aqk = A[3 * q + k];
                    A[3 * p + k] = c * apk - s * aqk;
                    A[3 * q + k] = s * apk + c * aqk;
                }
                for (int k = 0; k < 3; k++) {
                    double vkp = V[3 * k + p], vkq = V[3 * k + q];
                    V[3 * k + p] = c * vkp - s * vkq;
                    V[3 * k + q] = s * vkp + c * vkq;
                }
            }
    }
    double lam[3] = {A[0] > 0.0 ? A[0] : 0.0, A[4] > 0.0 ? A[4] : 0.0, A[8] > 0.0 ? A[8] : 0.0};
    if (lam[0] == 0.0 && lam[1] == 0.0 && lam[2] == 0.0)
        return 0;
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            out[3 * r + c] = V[3 * r] * lam[0] * V[3 * c] + V[3 * r + 1] * lam[1] * V[3 * c + 1]
                             + V[3 * r + 2] * lam[2] * V[3 * c + 2];
    return 1;
}

/* smooth_step(motion (18: R, t, omega, v), dt, R, t, cov (6,6), gains (turn_accel rad/s², accel mm/s², keep),
 *             innovations (19: weight, turn turnᵀ, shift shiftᵀ) in/out, out_motion (18), filtered (6,6),
 *             reported (6,6)): ReferenceTracker._smooth's step once the filter runs (see vision/reference.py) */
static const Spec SMOOTH_STEP = {"smooth_step", "", 9, {
    {"motion", F64, 1, IN, {18}},
    {"R", F64, 2, IN, {3, 3}},
    {"t", F64, 1, FLAT, {3}},
    {"cov", F64, 2, IN, {6, 6}},
    {"gains", F64, 1, IN, {3}},
    {"innovations", F64, 1, OUT, {19}},
    {"out_motion", F64, 1, OUT, {18}},
    {"filtered", F64, 2, OUT, {6, 6}},
    {"reported", F64, 2, OUT, {6, 6}},
}};

PyObject *smooth_step(PyObject *self, PyObject *args)
{
    PyObject *o[9];
    double dt;
    Args a;
    if (!PyArg_ParseTuple(args, "OdOOOOOOOO", &o[0], &dt, &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8])
        || !acquire(&SMOOTH_STEP, o, &a) || !check_range(&a, "dt", dt, 1e-9, 1e6) || !finite_arg(&a, 4))
        return NULL;
    const double *m = cdbl(&a, 0), *PR = cdbl(&a, 1), *pt = cdbl(&a, 2), *cov = cdbl(&a, 3), *gains = cdbl(&a, 4);
    double *inn = dbl(&a, 5), *om = dbl(&a, 6), *filt = dbl(&a, 7), *rep = dbl(&a, 8);
    const double *mR = m, *mt = m + 9, *mw = m + 12, *mv = m + 15;
    double w[3] = {mw[0] * dt, mw[1] * dt, mw[2] * dt}, E[9], r_pred[9], t_pred[3], turn[3], shift[3], D[9], RT[9];
    rodrigues(w, E);
    matmul(E, mR, r_pred, 3, 3, 3);
    for (int i = 0; i < 3; i++) t_pred[i] = mt[i] + mv[i] * dt;
    transpose(r_pred, RT, 3, 3);
    matmul(PR, RT, D, 3, 3, 3);  /* pose.R r_predᵀ */
    rotation_log(D, turn);
    for (int i = 0; i < 3; i++) shift[i] = pt[i] - t_pred[i];
    double vw = (cov[0] + cov[7] + cov[14]) / 3.0, vt = (cov[21] + cov[28] + cov[35]) / 3.0;
    /* floored as _smooth_step's max(v, 1e-12), which keeps a NaN a NaN */
    double sd_w = sqrt(vw > 1e-12 || vw != vw ? vw : 1e-12), sd_t = sqrt(vt > 1e-12 || vt != vt ? vt : 1e-12);
    double a_w, b_w, a_t, b_t;
    alpha_beta(gains[0] * dt * dt / sd_w, &a_w, &b_w);
    alpha_beta(gains[1] * dt * dt / sd_t, &a_t, &b_t);
    double aw[3] = {a_w * turn[0], a_w * turn[1], a_w * turn[2]};
    rodrigues(aw, E);
    matmul(E, r_pred, om, 3, 3, 3);  /* the filtered rotation */
    for (int i = 0; i < 3; i++) {
        om[9 + i] = t_pred[i] + a_t * shift[i];
        om[12 + i] = mw[i] + b_w * turn[i] / dt;
        om[15 + i] = mv[i] + b_t * shift[i] / dt;
    }
    double d[6] = {sqrt(a_w), sqrt(a_w), sqrt(a_w), sqrt(a_t), sqrt(a_t), sqrt(a_t)};
    for (int r = 0; r < 6; r++)
        for (int c = 0; c < 6; c++)
            filt[6 * r + c] = rep[6 * r + c] = cov[6 * r + c] * d[r] * d[c];
    double keep = gains[2];
    inn[0] = keep * inn[0] + 1.0;
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++) {
            inn[1 + 3 * r + c] = keep * inn[1 + 3 * r + c] + turn[r] * turn[c];
            inn[10 + 3 * r + c] = keep * inn[10 + 3 * r + c] + shift[r] * shift[c];
        }
    /* the rotation block in the camera frame (where `turn` is) against the innovations of the last second */
    double cw[9], tmp[9], rw[9], M[9], lag[9];
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            cw[3 * r + c] = cov[6 * r + c];
    matmul(PR, cw, tmp, 3, 3, 3);
    transpose(PR, RT, 3, 3);
    matmul(tmp, RT, rw, 3, 3, 3);
    for (int i = 0; i < 9; i++) M[i] = inn[1 + i] / inn[0] - rw[i] / (1.0 - a_w);
    if (psd_part(M, lag)) {
        double g = (1.0 - a_w) * (1.0 - a_w);
        matmul(RT, lag, tmp, 3, 3, 3);  /* pose.Rᵀ lag pose.R */
        matmul(tmp, PR, M, 3, 3, 3);
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 3; c++)
                rep[6 * r + c] += g * M[3 * r + c];
    }
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            M[3 * r + c] = inn[10 + 3 * r + c] / inn[0] - cov[6 * (3 + r) + 3 + c] / (1.0 - a_t);
    if (psd_part(M, lag)) {
        double g = (1.0 - a_t) * (1.0 - a_t);
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 3; c++)
                rep[6 * (3 + r) + 3 + c] += g * lag[3 * r + c];
    }
    release(&a);
    Py_RETURN_NONE;
}

/* sigmas68(info, sigma2, t, ref_R, ref_t, ref_cov, z68, out): uncertainty.object_sigmas_mm for m
 * objects in one call: each fit's translation covariance sigma² (JᵀJ)⁻¹[3:, 3:], carried into the
 * reference frame with the reference's own covariance (uncertainty._in_reference), and the radius
 * holding 68 % of it (uncertainty.radii68; z68 its normal quantile). False when an information
 * matrix is singular (the caller's numpy path then takes the pseudo-inverse). */
static const Spec SIGMAS68 = {"sigmas68", "m", 7, {
    {"info", F64, 3, IN, {VAR(0), 6, 6}},
    {"sigma2", F64, 1, FLAT, {VAR(0)}},
    {"t", F64, 2, IN, {VAR(0), 3}},
    {"ref_R", F64, 2, IN, {3, 3}},
    {"ref_t", F64, 1, FLAT, {3}},
    {"ref_cov", F64, 2, IN, {6, 6}},
    {"out", F64, 1, OUT, {VAR(0)}},
}};

PyObject *sigmas68(PyObject *self, PyObject *args)
{
    PyObject *o[7];
    double z68;
    Args a;
    if (!PyArg_ParseTuple(args, "OOOOOOdO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &z68, &o[6])
        || !acquire(&SIGMAS68, o, &a) || !check_range(&a, "z68", z68, -10.0, 10.0))
        return NULL;
    Py_ssize_t m = a.var[0];
    const double *info = cdbl(&a, 0), *s2 = cdbl(&a, 1), *t = cdbl(&a, 2), *R = cdbl(&a, 3), *rt = cdbl(&a, 4);
    const double *rc = cdbl(&a, 5);
    double *out = dbl(&a, 6);
    int ok = 1;
    for (Py_ssize_t i = 0; i < m && ok; i++) {
        /* the translation block of the inverse: three solves against e3, e4, e5 */
        double ct[9];
        for (int c = 0; c < 3 && ok; c++) {
            double A[36], b[6] = {0, 0, 0, 0, 0, 0};
            memcpy(A, info + 36 * i, sizeof A);
            b[3 + c] = 1.0;
            ok = solve6(A, b);
            for (int r = 0; r < 3; r++)
                ct[3 * r + c] = s2[i] * b[3 + r];
        }
        if (!ok)
            break;
        /* p_ref = Rᵀ (p - t_ref); a = [[p_ref]x, -Rᵀ] (3 x 6) */
        double d[3] = {t[3 * i] - rt[0], t[3 * i + 1] - rt[1], t[3 * i + 2] - rt[2]}, p[3], RT[9];
        transpose(R, RT, 3, 3);
        rigid(RT, NULL, d, p);
        double a[18] = {0, -p[2], p[1], -R[0], -R[3], -R[6],
                        p[2], 0, -p[0], -R[1], -R[4], -R[7],
                        -p[1], p[0], 0, -R[2], -R[5], -R[8]};
        /* Rᵀ ct R + a rc aᵀ */
        double aT[18], tmp[18], c[9], more[9];
        transpose(a, aT, 3, 6);
        matmul(ct, R, tmp, 3, 3, 3);
        matmul(RT, tmp, c, 3, 3, 3);
        matmul(a, rc, tmp, 3, 6, 6);
        matmul(tmp, aT, more, 3, 6, 3);
        for (int j = 0; j < 9; j++)
            c[j] += more[j];
        /* |e|² = Σ λ z²: its mean and variance from the trace and the (symmetrized) squared entries */
        double s1 = c[0] + c[4] + c[8], sq = 0.0;
        for (int r = 0; r < 3; r++)
            for (int k = 0; k < 3; k++) {
                double e = 0.5 * (c[3 * r + k] + c[3 * k + r]);
                sq += e * e;
            }
        if (s1 != s1 || sq != sq) {
            ok = 0;  /* a NaN in a fit: no radius of 0 claiming certainty; numpy's path answers */
            break;
        }
        if (!(s1 > 0.0) || !(sq > 0.0)) {
            out[i] = 0.0;
            continue;
        }
        double scale = sq / s1, dof = s1 * s1 / sq, h = 2.0 / (9.0 * dof);
        double w = 1.0 - h + z68 * sqrt(h), q = dof * w * w * w;
        out[i] = sqrt(scale * (q > 0.0 ? q : 0.0));
    }

    release(&a);
    return PyBool_FromLong(ok);
}

/* deskew(now (n,4,2), rows (n,4), ideal1 (m1,4,2), rows1 (m1,4), k1 (n,) int64, dt1, ideal2 (m2,4,2),
 *        rows2 (m2,4), k2 (n,) int64, dt2, mid, row_time, out (n,4,2), velocity (n,2), gain (n,)):
 * RollingShutter.correct's corners. Face i was seen in the frame dt1 s before (as its row k1[i]
 * there; -1: not) and dt2 s before (k2[i]); each corner's path through its sightings (the parabola
 * through three, the line through two), each at its own row's time, taken at the middle row's
 * instant; `velocity` the face's corners' mean over the last two sightings (px/s); `gain` what that
 * does to independent corner noise, sqrt of the mean over its corners of the weights' squares (an
 * extrapolation above the middle row amplifies it, an interpolation below averages it). A face not
 * seen before (or at a row outside the frame before's) is copied, with a velocity of 0 and a gain of 1. */
static const Spec DESKEW = {"deskew", "nab", 11, {
    {"now", F64, 3, IN, {VAR(0), 4, 2}},
    {"rows", F64, 2, IN, {VAR(0), 4}},
    {"ideal1", F64, 3, IN, {VAR(1), 4, 2}},
    {"rows1", F64, 2, IN, {VAR(1), 4}},
    {"k1", I64, 1, IN, {VAR(0)}},
    {"ideal2", F64, 3, IN, {VAR(2), 4, 2}},
    {"rows2", F64, 2, IN, {VAR(2), 4}},
    {"k2", I64, 1, IN, {VAR(0)}},
    {"out", F64, 3, OUT, {VAR(0), 4, 2}},
    {"velocity", F64, 2, OUT, {VAR(0), 2}},
    {"gain", F64, 1, OUT, {VAR(0)}},
}};

PyObject *deskew(PyObject *self, PyObject *args)
{
    PyObject *o[11];
    double dt1, dt2, mid, row_time;
    Args g;
    if (!PyArg_ParseTuple(args, "OOOOOdOOOdddOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &dt1, &o[5], &o[6], &o[7],
                          &dt2, &mid, &row_time, &o[8], &o[9], &o[10])
        || !acquire(&DESKEW, o, &g) || !check_finite(&g, "dt1", dt1) || !check_finite(&g, "dt2", dt2)
        || !check_finite(&g, "mid", mid) || !check_finite(&g, "row_time", row_time))
        return NULL;
    Py_ssize_t n = g.var[0], m1 = g.var[1], m2 = g.var[2];
    const double *P0 = cdbl(&g, 0), *R0 = cdbl(&g, 1), *P1 = cdbl(&g, 2), *R1 = cdbl(&g, 3);
    const double *P2 = cdbl(&g, 5), *R2 = cdbl(&g, 6);
    const long long *K1 = (const long long *)g.view[4].buf, *K2 = (const long long *)g.view[7].buf;
    double *out = dbl(&g, 8), *vel = dbl(&g, 9), *gain = dbl(&g, 10);
    for (Py_ssize_t i = 0; i < n; i++) {
        long long a = K1[i], b = K2[i];
        int two = a >= 0 && a < m1, three = two && b >= 0 && b < m2;
        vel[2 * i] = vel[2 * i + 1] = 0.0;
        double ww = 0.0;
        for (int c = 0; c < 4; c++) {
            const double *p0 = P0 + 8 * i + 2 * c;
            double *q = out + 8 * i + 2 * c;
            if (!two) {
                q[0] = p0[0];
                q[1] = p0[1];
                ww += 1.0;
                continue;
            }
            const double *p1 = P1 + 8 * a + 2 * c;
            double t0 = (R0[4 * i + c] - mid) * row_time, t1 = -dt1 + (R1[4 * a + c] - mid) * row_time;
            vel[2 * i] += 0.25 * (p0[0] - p1[0]) / (t0 - t1);
            vel[2 * i + 1] += 0.25 * (p0[1] - p1[1]) / (t0 - t1);
            if (three) {
                const double *p2 = P2 + 8 * b + 2 * c;
                double t2 = -dt2 + (R2[4 * b + c] - mid) * row_time;
                double w0 = t1 * t2 / ((t1 - t0) * (t2 - t0)), w1 = t0 * t2 / ((t0 - t1) * (t2 - t1));
                double w2 = t0 * t1 / ((t0 - t2) * (t1 - t2));
                q[0] = w0 * p0[0] + w1 * p1[0] + w2 * p2[0];
                q[1] = w0 * p0[1] + w1 * p1[1] + w2 * p2[1];
                ww += w0 * w0 + w1 * w1 + w2 * w2;
            } else {
                double w1 = t0 / (t0 - t1);
                q[0] = p0[0] + w1 * (p1[0] - p0[0]);
                q[1] = p0[1] + w1 * (p1[1] - p0[1]);
                ww += (1.0 - w1) * (1.0 - w1) + w1 * w1;
            }
        }
        gain[i] = sqrt(0.25 * ww);
    }

    release(&g);
    Py_RETURN_NONE;
}

/* inverse6(a, out): out <- a⁻¹ for one 6x6 matrix (a fit's JᵀJ), by solve6 against each unit vector;
 * False when a is singular or nearly so, its product with the answer 1e-6 off the identity (the
 * caller's pseudo-inverse answers).
 * np.linalg.inv's wrapper costs ~15-40 us a call on this 6x6, the arithmetic ~1 us. */
static const Spec INVERSE6 = {"inverse6", "", 2, {
    {"a", F64, 2, IN, {6, 6}},
    {"out", F64, 2, OUT, {6, 6}},
}};

PyObject *inverse6(PyObject *self, PyObject *args)
{
    PyObject *o[2];
    Args g;
    if (!PyArg_ParseTuple(args, "OO", &o[0], &o[1]) || !acquire(&INVERSE6, o, &g))
        return NULL;
    const double *a = cdbl(&g, 0);
    double *out = dbl(&g, 1);
    int ok = 1;
    for (int c = 0; c < 6 && ok; c++) {
        double A[36], b[6] = {0, 0, 0, 0, 0, 0};
        memcpy(A, a, sizeof A);
        b[c] = 1.0;
        ok = solve6(A, b);
        for (int r = 0; r < 6; r++)
            out[6 * r + c] = b[r];
    }
    /* (nearly) singular: A X strays from the identity (a pivot of rounding noise passes solve6) */
    for (int r = 0; r < 6 && ok; r++)
        for (int c = 0; c < 6 && ok; c++) {
            double e = r == c ? -1.0 : 0.0;
            for (int k = 0; k < 6; k++)
                e += a[6 * r + k] * out[6 * k + c];
            ok = fabs(e) <= 1e-6;  /* (false for a NaN too) */
        }
    release(&g);
    return PyBool_FromLong(ok);
}

/* rotations(ra, rb, w, out_w, out_r): a track's turn (vision/motion.py) -- out_w <- the rotation vector of
 * raᵀ rb (the turn from one sighting to the next, body frame) and out_r <- ra exp([w]x) (the last
 * orientation turned on by w); either pair may be None. In Python floats and numpy ~10 us a call. */
static const Spec ROTATIONS = {"rotations", "", 5, {
    {"ra", F64, 2, OPTIONAL, {3, 3}},
    {"rb", F64, 2, OPTIONAL, {3, 3}},
    {"w", F64, 1, OPTIONAL | FLAT, {3}},
    {"out_w", F64, 1, OUT | OPTIONAL | FLAT, {3}},
    {"out_r", F64, 2, OUT | OPTIONAL, {3, 3}},
}};

PyObject *rotations(PyObject *self, PyObject *args)
{
    PyObject *o[5];
    Args a;
    if (!PyArg_ParseTuple(args, "OOOOO", &o[0], &o[1], &o[2], &o[3], &o[4]) || !acquire(&ROTATIONS, o, &a))
        return NULL;
    const double *ra = cdbl(&a, 0);
    if (ra && a.held[1] && a.held[3]) {
        double rt[9], m[9];
        transpose(ra, rt, 3, 3);
        matmul(rt, cdbl(&a, 1), m, 3, 3, 3);
        rotation_log(m, dbl(&a, 3));
    }
    if (ra && a.held[2] && a.held[4]) {
        double e[9];
        rodrigues(cdbl(&a, 2), e);
        matmul(ra, e, dbl(&a, 4), 3, 3, 3);
    }
    release(&a);
    Py_RETURN_NONE;
}
