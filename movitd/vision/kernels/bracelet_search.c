/* The bracelet search: PoseSolver._bracelet's candidate paths (IPPE per face, the scores, the choice,
 * the refinement) in one call each -- in Python, dozens of small numpy calls, a bracelet's solve took
 * 83-192 us, through these 25-80 (medians on bench/bench_speed.py's frames; tests/test_pose_tracked.py
 * holds them to Python's) -- and search.facing_faces, the faces of an object that turn toward the
 * camera at a predicted pose and where their corners will be (vision/pose.py, vision/search.py).
 *
 * As in ippe_refine.c, the intrinsics and the counts are checked at the door and the corners and
 * poses are data: a NaN among them gives 0 ("not solved": the caller's Python path) or no face. */
#include "kernels.h"

#define SEARCH_MAX_FACES 16

static void stable_order(const double *score, int n, int *order)
{
    /* indices by ascending score, ties in the order given (Python's sort) */
    for (int a = 0; a < n; a++) {
        order[a] = a;
        for (int b = a; b > 0 && score[order[b]] < score[order[b - 1]]; b--) {
            int tmp = order[b]; order[b] = order[b - 1]; order[b - 1] = tmp;
        }
    }
}


/* one_face(ideal (4, 2), k, size, face R, centre, normal, obj (4, 3), prior R, prior t, ratio, iterations,
 *          R (3, 3) out, t (3,) out, info (6, 6) out, out (2,) out): PoseSolver._bracelet's path for one
 * face of a tracked bracelet in one call -- both IPPE poses of the face carried to the bracelet (scored
 * by their per-corner RMS, IPPE's own error x sqrt 2), the prior scored by its RMS over the same corners,
 * the candidates within `ratio` of the best (no lower than 0.05 px) and of them the one turned least from
 * the prior, a short Gauss-Newton from it, and `out` the fit's RMS and the face's view angle (deg).
 * Returns 1, or 0 where IPPE gave no two finite poses or a score is NaN (the caller's Python path:
 * its cv2 fallbacks and its sort are the reference there). */
static const Spec ONE_FACE = {"one_face", "", 12, {
    {"ideal", F64, 2, FLAT, {4, 2}},
    {"k", F64, 1, FLAT, {4}},
    {"face_R", F64, 2, FLAT, {3, 3}},
    {"face_c", F64, 1, FLAT, {3}},
    {"normal", F64, 1, FLAT, {3}},
    {"obj", F64, 2, FLAT, {4, 3}},
    {"prior_R", F64, 2, FLAT, {3, 3}},
    {"prior_t", F64, 1, FLAT, {3}},
    {"R", F64, 2, OUT, {3, 3}},
    {"t", F64, 1, OUT | FLAT, {3}},
    {"info", F64, 2, OUT, {6, 6}},
    {"out", F64, 1, OUT, {2}},
}};

PyObject *one_face(PyObject *self, PyObject *args)
{
    PyObject *o[12];
    double size, ratio;
    int iterations;
    Args a;
    if (!PyArg_ParseTuple(args, "OOdOOOOOOdiOOOO", &o[0], &o[1], &size, &o[2], &o[3], &o[4], &o[5], &o[6], &o[7],
                          &ratio, &iterations, &o[8], &o[9], &o[10], &o[11])
        || !acquire(&ONE_FACE, o, &a) || !check_intrinsics(&a, 1) || !check_range(&a, "size", size, 1e-9, 1e9)
        || !check_range(&a, "ratio", ratio, 0.0, 1e6) || !check_count(&a, "iterations", iterations, 0, MAX_ITERATIONS))
        return NULL;
    const double *uv = cdbl(&a, 0), *k = cdbl(&a, 1), *FR = cdbl(&a, 2), *fc = cdbl(&a, 3), *fn = cdbl(&a, 4);
    const double *X = cdbl(&a, 5), *pR = cdbl(&a, 6), *pt = cdbl(&a, 7);
    double *R = dbl(&a, 8), *t = dbl(&a, 9), *info = dbl(&a, 10), *out = dbl(&a, 11);
    double err[2], cR[27], ct[9], score[3], res[4], Rm[18], tm[6];
    long solved = 0;
    if (carried_ippe(uv, k, size, FR, fc, cR, ct, err, Rm, tm)) {
        score[0] = sqrt(2.0) * err[0];  /* IPPE's error is per coordinate (pose.IPPE_TO_RMS) */
        score[1] = sqrt(2.0) * err[1];
        memcpy(cR + 18, pR, 9 * sizeof(double));
        memcpy(ct + 6, pt, 3 * sizeof(double));
        cost_and_normal(X, uv, 4, k, pR, pt, NULL, NULL, res);
        score[2] = rms_of(res, 4);
        if (score[2] == score[2]) {
            int order[3];
            stable_order(score, 3, order);
            double e0 = score[order[0]], limit = ratio * (e0 > 0.05 ? e0 : 0.05);
            int chosen = -1;
            double best = INFINITY;
            for (int r = 0; r < 3; r++) {
                int i = order[r];
                if (!(score[i] < limit))
                    continue;
                /* pose.angle_deg to the prior: trace(aᵀb) */
                double tr = 0.0;
                for (int j = 0; j < 9; j++)
                    tr += cR[9 * i + j] * pR[j];
                double c = (tr - 1.0) / 2.0;
                double angle = acos(c < -1.0 ? -1.0 : (c > 1.0 ? 1.0 : c));
                if (chosen < 0 || angle < best) {
                    chosen = i;
                    best = angle;
                }
            }
            if (chosen < 0)
                chosen = order[0];
            memcpy(R, cR + 9 * chosen, 9 * sizeof(double));
            memcpy(t, ct + 3 * chosen, 3 * sizeof(double));
            gauss_newton(X, uv, 4, k, R, t, iterations, res, info);
            out[0] = rms_of(res, 4);
            out[1] = view_deg(R, t, fn, fc);
            solved = 1;
        }
    }
    release(&a);
    return PyLong_FromLong(solved);
}

/* bracelet_search(ideal (4n, 2), k, sizes (n,), face Rs (n, 3, 3), centres (n, 3), normals (n, 3),
 *                 obj (4n, 3), prior R (3, 3) or None, prior t (3,) or None, near_iterations, iterations,
 *                 outlier_px, R (3, 3) out, t (3,) out, info (6, 6) out, out (3,) out):
 * PoseSolver._bracelet's candidate search in one call, for a bracelet with no prior that held (none
 * within PRIOR_MAX_AGE_NS: a wrist back in view; or the tracked fit missed a face). One face: its
 * IPPE poses carried to the bracelet, the better (IPPE's error x sqrt 2, stable order) refined for
 * `near_iterations`. More: every face's two IPPE poses carried to the bracelet, after the prior
 * when there is one, each scored by its RMS over all the corners; the best refined for `iterations`,
 * then the face whose corners sit furthest off (their mean distance) dropped when beyond
 * `outlier_px` and the rest refined again. `out`: the RMS over the corners kept, the view angle (deg)
 * of the first face kept, and the index of the face dropped (-1: none). Returns 1, or 0 where a face's
 * IPPE gave no two finite poses or a score is NaN (the caller's Python path: its cv2 fallbacks and its
 * sort are the reference there), there are more than SEARCH_MAX_FACES faces, or one with a prior
 * (one_face's case). */
static const Spec BRACELET_SEARCH = {"bracelet_search", "no", 13, {
    {"ideal", F64, 2, IN, {VAR(1), 2}},
    {"k", F64, 1, FLAT, {4}},
    {"sizes", F64, 1, IN, {VAR(0)}},
    {"face_Rs", F64, 3, FLAT, {VAR(0), 3, 3}},
    {"centres", F64, 2, IN, {VAR(0), 3}},
    {"normals", F64, 2, IN, {VAR(0), 3}},
    {"obj", F64, 2, IN, {VAR(1), 3}},
    {"prior_R", F64, 2, OPTIONAL, {3, 3}},
    {"prior_t", F64, 1, OPTIONAL | FLAT, {3}},
    {"R", F64, 2, OUT, {3, 3}},
    {"t", F64, 1, OUT | FLAT, {3}},
    {"info", F64, 2, OUT, {6, 6}},
    {"out", F64, 1, OUT, {3}},
}};

PyObject *bracelet_search(PyObject *self, PyObject *args)
{
    PyObject *o[13];
    int near_iterations, iterations;
    double outlier_px;
    Args a;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOiidOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8],
                          &near_iterations, &iterations, &outlier_px, &o[9], &o[10], &o[11], &o[12])
        || !acquire(&BRACELET_SEARCH, o, &a) || !check_intrinsics(&a, 1)
        || !check_count(&a, "near_iterations", near_iterations, 0, MAX_ITERATIONS)
        || !check_count(&a, "iterations", iterations, 0, MAX_ITERATIONS)
        || !check_range(&a, "outlier_px", outlier_px, 0.0, 1e9))
        return NULL;
    Py_ssize_t n = a.var[0];
    int prior = a.held[7];
    if (a.held[7] != a.held[8])
        return input_error(&a, "prior_R", "and prior_t: both or neither"), NULL;
    if (a.var[1] != 4 * n)
        return input_error(&a, "ideal", "%zd corners for %zd faces", a.var[1], n), NULL;
    const double *sizes = cdbl(&a, 2);
    for (Py_ssize_t f = 0; f < n; f++)
        if (!check_range(&a, "sizes", sizes[f], 1e-9, 1e9))
            return NULL;
    const double *uv = cdbl(&a, 0), *k = cdbl(&a, 1), *FR = cdbl(&a, 3), *fc = cdbl(&a, 4), *fn = cdbl(&a, 5);
    const double *X = cdbl(&a, 6), *pR = cdbl(&a, 7), *pt = cdbl(&a, 8);
    double *R = dbl(&a, 9), *t = dbl(&a, 10), *info = dbl(&a, 11), *out = dbl(&a, 12);
    long solved = 0;
    if (n >= 1 && n <= SEARCH_MAX_FACES && !(n == 1 && prior)) {
        /* the candidates: the prior first, then each face's two, as the Python path lists them */
        double cR[9 * (2 * SEARCH_MAX_FACES + 1)], ct[3 * (2 * SEARCH_MAX_FACES + 1)], score[2 * SEARCH_MAX_FACES + 1];
        double res[4 * SEARCH_MAX_FACES], err[2], Rm[18], tm[6];
        int m = 0, finite = 1;
        if (prior) {
            memcpy(cR, pR, 9 * sizeof(double));
            memcpy(ct, pt, 3 * sizeof(double));
            m = 1;
        }
        for (Py_ssize_t f = 0; f < n && finite; f++) {
            finite = carried_ippe(uv + 8 * f, k, sizes[f], FR + 9 * f, fc + 3 * f, cR + 9 * m, ct + 3 * m, err, Rm, tm);
            if (n == 1) {
                score[m] = sqrt(2.0) * err[0];  /* one face: IPPE's own error over these corners (IPPE_TO_RMS) */
                score[m + 1] = sqrt(2.0) * err[1];
            }
            m += 2;
        }
        for (int c = 0; c < m && finite && n > 1; c++) {
            cost_and_normal(X, uv, 4 * n, k, cR + 9 * c, ct + 3 * c, NULL, NULL, res);
            score[c] = rms_of(res, 4 * n);
            finite &= score[c] == score[c];
        }
        if (finite) {
            int order[2 * SEARCH_MAX_FACES + 1];
            stable_order(score, m, order);
            memcpy(R, cR + 9 * order[0], 9 * sizeof(double));
            memcpy(t, ct + 3 * order[0], 3 * sizeof(double));
            gauss_newton(X, uv, 4 * n, k, R, t, n == 1 ? near_iterations : iterations, res, info);
            Py_ssize_t kept = n, dropped = -1;
            if (n > 1) {
                /* the face whose corners sit furthest off (the first such), dropped beyond outlier_px */
                double worst = -INFINITY;
                for (Py_ssize_t f = 0; f < n; f++) {
                    double mean = (res[4 * f] + res[4 * f + 1] + res[4 * f + 2] + res[4 * f + 3]) * 0.25;
                    if (mean > worst) {
                        worst = mean;
                        dropped = f;
                    }
                }
                if (worst > outlier_px) {
                    double X2[12 * SEARCH_MAX_FACES], uv2[8 * SEARCH_MAX_FACES];
                    for (Py_ssize_t f = 0, j = 0; f < n; f++) {
                        if (f == dropped)
                            continue;
                        memcpy(X2 + 12 * j, X + 12 * f, 12 * sizeof(double));
                        memcpy(uv2 + 8 * j, uv + 8 * f, 8 * sizeof(double));
                        j++;
                    }
                    kept = n - 1;
                    gauss_newton(X2, uv2, 4 * kept, k, R, t, iterations, res, info);
                } else {
                    dropped = -1;
                }
            }
            Py_ssize_t first = dropped == 0 ? 1 : 0;
            out[0] = rms_of(res, 4 * kept);
            out[1] = view_deg(R, t, fn + 3 * first, fc + 3 * first);
            out[2] = (double)dropped;
            solved = 1;
        }
    }
    release(&a);
    return PyLong_FromLong(solved);
}

/* facing(centres, normals, corners, R, t, cos_min, k, to_image, pad, step, out_uv, out_facing):
 * search.facing_faces for one object at pose (R, t): which of its n faces turn toward the camera
 * (the cosine between the outward normal and the line of sight above cos_min, the centre in
 * front) and their corners in the image (pinhole, then the lens's to_image table: the detector's
 * own distortion, < 0.002 px from cv2.projectPoints inside the frame). Returns how many face. */
static const Spec FACING = {"facing", "n", 9, {
    {"centres", F64, 2, IN, {VAR(0), 3}},
    {"normals", F64, 2, IN, {VAR(0), 3}},
    {"corners", F64, 3, FLAT, {VAR(0), 4, 3}},
    {"R", F64, 2, IN, {3, 3}},
    {"t", F64, 1, FLAT, {3}},
    {"k", F64, 1, FLAT, {4}},
    {"to_image", F32, 3, OPTIONAL, {ANY, ANY, 2}},
    {"out_uv", F64, 3, OUT, {VAR(0), 4, 2}},
    {"out_facing", U8, 1, OUT, {VAR(0)}},
}};

PyObject *facing(PyObject *self, PyObject *args)
{
    PyObject *o[9];
    double cos_min, pad, step;
    Args a;
    Lens lens;
    if (!PyArg_ParseTuple(args, "OOOOOdOOddOO", &o[0], &o[1], &o[2], &o[3], &o[4], &cos_min, &o[5], &o[6], &pad, &step,
                          &o[7], &o[8])
        || !acquire(&FACING, o, &a) || !check_intrinsics(&a, 5) || !check_finite(&a, "cos_min", cos_min)
        || !lens_of(&a, 6, pad, step, &lens))
        return NULL;
    Py_ssize_t n = a.var[0];
    const double *C = cdbl(&a, 0), *N = cdbl(&a, 1), *X = cdbl(&a, 2), *R = cdbl(&a, 3), *t = cdbl(&a, 4);
    const double *k = cdbl(&a, 5);
    double *uv = dbl(&a, 7);
    unsigned char *out = u8(&a, 8);
    long count = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        double c[3], m[3];
        rigid(R, t, C + 3 * i, c);
        rigid(R, NULL, N + 3 * i, m);
        double dist = sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        out[i] = dist > 0.0 && -(m[0] * c[0] + m[1] * c[1] + m[2] * c[2]) / dist > cos_min && c[2] > 1.0;
        if (!out[i])
            continue;
        count++;
        for (int j = 0; j < 4; j++) {
            const double *x = X + 12 * i + 3 * j;
            double p[3];
            rigid(R, t, x, p);
            double *q = uv + 8 * i + 2 * j;
            q[0] = k[0] * p[0] / p[2] + k[2];
            q[1] = k[1] * p[1] / p[2] + k[3];
        }
        lens_points(&lens, uv + 8 * i, 4);
    }
    release(&a);
    return PyLong_FromLong(count);
}
