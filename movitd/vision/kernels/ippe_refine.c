/* IPPE for a square and the pose refinements: the Gauss-Newton refinement cv2.solvePnPRefineLM
 * does (a bracelet's 8 corners cost 52-76 us there, ~23 us an iteration, and 5 us here, called
 * from Python: tests/test_pose_tracked.py holds the two to each other), both IPPE poses of square
 * faces, and the reference's two candidate fits from one flat face (vision/pose.py,
 * vision/reference.py).
 *
 * The intrinsics, sizes and counts are checked at the door; the corners and poses are data, and a
 * NaN among them gives the NaN (or the 0 "not solved") the callers already answer with their cv2
 * paths: no index is ever taken from them. */
#include "kernels.h"

int check_intrinsics(Args *a, int i)
{
    /* k (fx, fy, cx, cy): finite, with focal lengths a division can use */
    const double *k = cdbl(a, i);
    if (!finite_arg(a, i))
        return 0;
    if (!(fabs(k[0]) > 1e-9 && fabs(k[1]) > 1e-9))
        return input_error(a, a->spec->args[i].name, "a focal length of 0");
    return 1;
}

void rodrigues(const double *w, double *R)
{
    /* exp([w]x), row-major */
    double th = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    double a, b;
    if (th < 1e-12) {
        a = 1.0;
        b = 0.5;
    } else {
        a = sin(th) / th;
        b = (1.0 - cos(th)) / (th * th);
    }
    double K[9] = {0, -w[2], w[1], w[2], 0, -w[0], -w[1], w[0], 0};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double kk = 0.0;
            for (int l = 0; l < 3; l++)
                kk += K[3 * i + l] * K[3 * l + j];
            R[3 * i + j] = (i == j) + a * K[3 * i + j] + b * kk;
        }
}

int solve6(double *A, double *b)
{
    /* A x = b in place (b <- x), Gaussian elimination with partial pivoting; 0 when singular */
    for (int c = 0; c < 6; c++) {
        int piv = c;
        for (int r = c + 1; r < 6; r++)
            if (fabs(A[6 * r + c]) > fabs(A[6 * piv + c])) piv = r;
        if (fabs(A[6 * piv + c]) < 1e-300) return 0;
        if (piv != c) {
            for (int k = 0; k < 6; k++) { double t = A[6 * c + k]; A[6 * c + k] = A[6 * piv + k]; A[6 * piv + k] = t; }
            double t = b[c]; b[c] = b[piv]; b[piv] = t;
        }
        for (int r = c + 1; r < 6; r++) {
            double f = A[6 * r + c] / A[6 * c + c];
            for (int k = c; k < 6; k++) A[6 * r + k] -= f * A[6 * c + k];
            b[r] -= f * b[c];
        }
    }
    for (int c = 5; c >= 0; c--) {
        double s = b[c];
        for (int k = c + 1; k < 6; k++) s -= A[6 * c + k] * b[k];
        b[c] = s / A[6 * c + c];
    }
    return 1;
}

double cost_and_normal(const double *X, const double *U, Py_ssize_t n, const double *k, const double *R,
                              const double *t, double *H, double *g, double *res)
{
    /* squared reprojection error at (R, t); with H, g: J^T J and J^T r for the perturbation
     * R exp([w]x), t + dt (vision/uncertainty.py's model); with res: each point's distance */
    double cost = 0.0;
    if (H) { memset(H, 0, 36 * sizeof(double)); memset(g, 0, 6 * sizeof(double)); }
    for (Py_ssize_t i = 0; i < n; i++) {
        const double *x = X + 3 * i;
        double p[3];
        rigid(R, t, x, p);
        double iz = 1.0 / p[2];
        double ru = k[0] * p[0] * iz + k[2] - U[2 * i], rv = k[1] * p[1] * iz + k[3] - U[2 * i + 1];
        cost += ru * ru + rv * rv;
        if (res) res[i] = sqrt(ru * ru + rv * rv);
        if (!H) continue;
        double du[6] = {k[0] * iz, 0.0, -k[0] * p[0] * iz * iz, 0.0, k[1] * iz, -k[1] * p[1] * iz * iz};
        /* dp/dw = -R [X]x: column j of [X]x is X x e_j */
        double sk[9] = {0, -x[2], x[1], x[2], 0, -x[0], -x[1], x[0], 0};
        double dpw[9];
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 3; c++)
                dpw[3 * r + c] = -(R[3 * r] * sk[c] + R[3 * r + 1] * sk[3 + c] + R[3 * r + 2] * sk[6 + c]);
        double J[2][6];
        for (int a = 0; a < 2; a++) {
            for (int c = 0; c < 3; c++) {
                J[a][c] = du[3 * a] * dpw[c] + du[3 * a + 1] * dpw[3 + c] + du[3 * a + 2] * dpw[6 + c];
                J[a][3 + c] = du[3 * a + c];
            }
        }
        for (int a = 0; a < 2; a++) {
            double r = a == 0 ? ru : rv;
            for (int c = 0; c < 6; c++) {
                g[c] += J[a][c] * r;
                for (int d = 0; d < 6; d++) H[6 * c + d] += J[a][c] * J[a][d];
            }
        }
    }
    return cost;
}

int gauss_newton(const double *X, const double *U, Py_ssize_t n, const double *k, double *R, double *t,
                        int iterations, double *res, double *info)
{
    /* refine's minimisation: (R, t) refined in place, each point's distance (res) and JᵀJ (info) at
     * the result; returns the iterations run */
    int done = 0;
    double H[36], g[6];
    double cost = cost_and_normal(X, U, n, k, R, t, H, g, NULL);
    for (; done < iterations; done++) {
        double A[36], step[6];
        memcpy(A, H, sizeof A);
        for (int c = 0; c < 6; c++) { A[7 * c] *= 1.0 + 1e-9; step[c] = -g[c]; }
        if (!solve6(A, step)) break;
        double scale = 1.0, Rn[9], tn[3], newcost = INFINITY;
        for (int tries = 0; tries < 5; tries++, scale *= 0.5) {
            double w[3] = {scale * step[0], scale * step[1], scale * step[2]}, E[9];
            rodrigues(w, E);
            matmul(R, E, Rn, 3, 3, 3);
            for (int r = 0; r < 3; r++) tn[r] = t[r] + scale * step[3 + r];
            newcost = cost_and_normal(X, U, n, k, Rn, tn, NULL, NULL, NULL);
            if (newcost <= cost) break;
        }
        if (!(newcost <= cost)) break;  /* no step lowers the error: at the minimum */
        memcpy(R, Rn, sizeof Rn);
        memcpy(t, tn, sizeof tn);
        double change = 0.0;
        for (int c = 0; c < 6; c++) change += scale * scale * step[c] * step[c];
        cost = cost_and_normal(X, U, n, k, R, t, H, g, NULL);
        if (change < 1e-18) { done++; break; }
    }
    cost_and_normal(X, U, n, k, R, t, info, g, res);
    return done;
}

/* -- IPPE for a square (Collins & Bartoli 2014), as cv2.solvePnPGeneric(SOLVEPNP_IPPE_SQUARE) computes it --
 * cv2's call costs 20-40 us, nearly all of it argument handling, undistortion and projectPoints;
 * the arithmetic is a few hundred flops. Same formulas: the homography of the square from its
 * four image points, its Jacobian at the centre, the two rotations, a least-squares translation
 * for each, and each pose's reprojection error in pixels (per coordinate, as cv2's). */

static void ippe_rotations(double j00, double j01, double j10, double j11, double p, double q, double *R1, double *R2)
{
    /* the rotation taking (p, q, 1) to the z axis, transposed (OpenCV's rotateVec2ZAxis, Rv = Ra^T) */
    double nrm = sqrt(p * p + q * q + 1.0), ax = p / nrm, ay = q / nrm, c = 1.0 / nrm;
    double rv[9];
    if (fabs(1.0 + c) < 1.1920928955078125e-07) {
        double r[9] = {1, 0, 0, 0, 1, 0, 0, 0, -1};
        memcpy(rv, r, sizeof rv);
    } else {
        double d = 1.0 / (1.0 + c);
        double ra[9] = {1.0 - ax * ax * d, -ax * ay * d, -ax, -ax * ay * d, 1.0 - ay * ay * d, -ay, ax, ay,
                        1.0 - (ax * ax + ay * ay) * d};
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                rv[3 * i + j] = ra[3 * j + i];
    }
    double b00 = rv[0] - p * rv[6], b01 = rv[1] - p * rv[7], b10 = rv[3] - q * rv[6], b11 = rv[4] - q * rv[7];
    double dtinv = 1.0 / (b00 * b11 - b01 * b10);
    double bi00 = dtinv * b11, bi01 = -dtinv * b01, bi10 = -dtinv * b10, bi11 = dtinv * b00;
    double a00 = bi00 * j00 + bi01 * j10, a01 = bi00 * j01 + bi01 * j11;
    double a10 = bi10 * j00 + bi11 * j10, a11 = bi10 * j01 + bi11 * j11;
    double t00 = a00 * a00 + a01 * a01, t01 = a00 * a10 + a01 * a11, t11 = a10 * a10 + a11 * a11;
    double gamma = sqrt(0.5 * (t00 + t11 + sqrt((t00 - t11) * (t00 - t11) + 4.0 * t01 * t01)));
    double r00 = a00 / gamma, r01 = a01 / gamma, r10 = a10 / gamma, r11 = a11 / gamma;
    double b0 = sqrt(-r00 * r00 - r10 * r10 + 1.0), b1 = sqrt(-r01 * r01 - r11 * r11 + 1.0);
    if (-r00 * r01 - r10 * r11 < 0)
        b1 = -b1;
    double c0 = r00 * r11 - r01 * r10;
    for (int i = 0; i < 3; i++) {
        const double *v = rv + 3 * i;
        R1[3 * i] = r00 * v[0] + r10 * v[1] + b0 * v[2];
        R1[3 * i + 1] = r01 * v[0] + r11 * v[1] + b1 * v[2];
        R1[3 * i + 2] = (b1 * r10 - b0 * r11) * v[0] + (b0 * r01 - b1 * r00) * v[1] + c0 * v[2];
        R2[3 * i] = r00 * v[0] + r10 * v[1] - b0 * v[2];
        R2[3 * i + 1] = r01 * v[0] + r11 * v[1] - b1 * v[2];
        R2[3 * i + 2] = (b0 * r11 - b1 * r10) * v[0] + (b1 * r00 - b0 * r01) * v[1] + c0 * v[2];
    }
}

static void ippe_translation(const double *obj, const double *img, const double *R, double *t)
{
    /* least squares over the 4 points (OpenCV's computeTranslation): obj (4, 2) on z = 0, img normalized */
    double A02 = 0, A12 = 0, A22 = 0, b0 = 0, b1 = 0, b2 = 0, n = 4.0;
    for (int i = 0; i < 4; i++) {
        double rx = R[0] * obj[2 * i] + R[1] * obj[2 * i + 1];
        double ry = R[3] * obj[2 * i] + R[4] * obj[2 * i + 1];
        double rz = R[6] * obj[2 * i] + R[7] * obj[2 * i + 1];
        double a2 = -img[2 * i], c2 = -img[2 * i + 1];
        A02 += a2;
        A12 += c2;
        A22 += a2 * a2 + c2 * c2;
        double bx = -a2 * rz - rx, by = -c2 * rz - ry;
        b0 += bx;
        b1 += by;
        b2 += a2 * bx + c2 * by;
    }
    double det = 1.0 / (n * n * A22 - n * A12 * A12 - A02 * n * A02);
    double S00 = n * A22 - A12 * A12, S01 = A02 * A12, S02 = -A02 * n;
    double S10 = A12 * A02, S11 = n * A22 - A02 * A02, S12 = -n * A12;
    double S20 = -n * A02, S21 = -n * A12, S22 = n * n;
    t[0] = det * (S00 * b0 + S01 * b1 + S02 * b2);
    t[1] = det * (S10 * b0 + S11 * b1 + S12 * b2);
    t[2] = det * (S20 * b0 + S21 * b1 + S22 * b2);
}

static double ippe_error(const double *obj, const double *uv, const double *k, const double *R, const double *t)
{
    /* per-coordinate RMS reprojection error in pixels, as solvePnPGeneric reports it */
    double e = 0.0;
    for (int i = 0; i < 4; i++) {
        double x = R[0] * obj[2 * i] + R[1] * obj[2 * i + 1] + t[0];
        double y = R[3] * obj[2 * i] + R[4] * obj[2 * i + 1] + t[1];
        double z = R[6] * obj[2 * i] + R[7] * obj[2 * i + 1] + t[2];
        double du = k[0] * x / z + k[2] - uv[2 * i], dv = k[1] * y / z + k[3] - uv[2 * i + 1];
        e += du * du + dv * dv;
    }
    return sqrt(e / 8.0);
}

void ippe_one(const double *uv, const double *k, double size, double *R, double *t, double *err)
{
    /* both poses of a square of side `size` (ArUco corner order) through 4 undistorted pixels, best first */
    double h = size / 2.0;
    const double obj[8] = {-h, h, h, h, h, -h, -h, -h};
    double img[8];
    for (int i = 0; i < 4; i++) {
        img[2 * i] = (uv[2 * i] - k[2]) / k[0];
        img[2 * i + 1] = (uv[2 * i + 1] - k[3]) / k[1];
    }
    /* the homography from the canonical square to the image (OpenCV's homographyFromSquarePoints) */
    double p1x = -img[0], p1y = -img[1], p2x = -img[2], p2y = -img[3];
    double p3x = -img[4], p3y = -img[5], p4x = -img[6], p4y = -img[7];
    double di = -1.0 / (h * (p1x * p2y - p2x * p1y - p1x * p4y + p2x * p3y - p3x * p2y + p4x * p1y + p3x * p4y - p4x * p3y));
    double H00 = di * (p1x * p3x * p2y - p2x * p3x * p1y - p1x * p4x * p2y + p2x * p4x * p1y - p1x * p3x * p4y
                       + p1x * p4x * p3y + p2x * p3x * p4y - p2x * p4x * p3y);
    double H01 = di * (p1x * p2x * p3y - p1x * p3x * p2y - p1x * p2x * p4y + p2x * p4x * p1y + p1x * p3x * p4y
                       - p3x * p4x * p1y - p2x * p4x * p3y + p3x * p4x * p2y);
    double H02 = di * h * (p1x * p2x * p3y - p2x * p3x * p1y - p1x * p2x * p4y + p1x * p4x * p2y - p1x * p4x * p3y
                           + p3x * p4x * p1y + p2x * p3x * p4y - p3x * p4x * p2y);
    double H10 = di * (p1x * p2y * p3y - p2x * p1y * p3y - p1x * p2y * p4y + p2x * p1y * p4y - p3x * p1y * p4y
                       + p4x * p1y * p3y + p3x * p2y * p4y - p4x * p2y * p3y);
    double H11 = di * (p2x * p1y * p3y - p3x * p1y * p2y - p1x * p2y * p4y + p4x * p1y * p2y + p1x * p3y * p4y
                       - p4x * p1y * p3y - p2x * p3y * p4y + p3x * p2y * p4y);
    double H12 = di * h * (p1x * p2y * p3y - p3x * p1y * p2y - p2x * p1y * p4y + p4x * p1y * p2y - p1x * p3y * p4y
                           + p3x * p1y * p4y + p2x * p3y * p4y - p4x * p2y * p3y);
    double H20 = -di * (p1x * p3y - p3x * p1y - p1x * p4y - p2x * p3y + p3x * p2y + p4x * p1y + p2x * p4y - p4x * p2y);
    double H21 = di * (p1x * p2y - p2x * p1y - p1x * p3y + p3x * p1y + p2x * p4y - p4x * p2y - p3x * p4y + p4x * p3y);
    double Ra[9], Rb[9], ta[3], tb[3];
    ippe_rotations(H00 - H20 * H02, H01 - H21 * H02, H10 - H20 * H12, H11 - H21 * H12, H02, H12, Ra, Rb);
    ippe_translation(obj, img, Ra, ta);
    ippe_translation(obj, img, Rb, tb);
    double ea = ippe_error(obj, uv, k, Ra, ta), eb = ippe_error(obj, uv, k, Rb, tb);
    int swap = !(ea <= eb);  /* NaN last */
    memcpy(R, swap ? Rb : Ra, sizeof Ra);
    memcpy(R + 9, swap ? Ra : Rb, sizeof Ra);
    memcpy(t, swap ? tb : ta, sizeof ta);
    memcpy(t + 3, swap ? ta : tb, sizeof ta);
    err[0] = swap ? eb : ea;
    err[1] = swap ? ea : eb;
}

int carried_ippe(const double *uv, const double *k, double size, const double *FR, const double *fc,
                        double *R, double *t, double *err, double *Rm, double *tm)
{
    /* both IPPE poses of one face carried to its object (pose.face_to_object: R_marker face_Rᵀ,
     * t_marker - R centre), R (2, 3, 3), t (2, 3), err (2) IPPE's own (per coordinate), best first,
     * and the marker's own poses in Rm (2, 3, 3), tm (2, 3); 0 where either is not finite (the
     * callers' Python paths then go to cv2) */
    double FT[9];
    ippe_one(uv, k, size, Rm, tm, err);
    if (!(isfinite(err[0]) && isfinite(err[1])))
        return 0;
    transpose(FR, FT, 3, 3);
    for (int i = 0; i < 2; i++) {
        matmul(Rm + 9 * i, FT, R + 9 * i, 3, 3, 3);
        double rc[3];
        rigid(R + 9 * i, NULL, fc, rc);
        for (int r = 0; r < 3; r++)
            t[3 * i + r] = tm[3 * i + r] - rc[r];
    }
    return 1;
}

double rms_of(const double *res, Py_ssize_t n)
{
    /* the RMS of n distances, summed in order */
    double ss = 0.0;
    for (Py_ssize_t i = 0; i < n; i++)
        ss += res[i] * res[i];
    return sqrt(ss / (double)n);
}

double view_deg(const double *R, const double *t, const double *normal, const double *centre)
{
    /* pose.view_angle_deg: a face's outward normal against its line of sight */
    double nrm[3], ctr[3];
    rigid(R, NULL, normal, nrm);
    rigid(R, t, centre, ctr);
    double c = -(nrm[0] * ctr[0] + nrm[1] * ctr[1] + nrm[2] * ctr[2]) / sqrt(ctr[0] * ctr[0] + ctr[1] * ctr[1] + ctr[2] * ctr[2]);
    return acos(c < -1.0 ? -1.0 : (c > 1.0 ? 1.0 : c)) * (180.0 / M_PI);
}


/* refine(obj (n,3), img (n,2), k (fx, fy, cx, cy), R (3,3) in/out, t (3,) in/out, iterations, res (n,) out,
 * info (6,6) out): Gauss-Newton on the reprojection error (ideal pixels, no distortion), a step that
 * raises the error halved up to 4 times; returns the iterations run */
static const Spec REFINE = {"refine", "n", 7, {
    {"obj", F64, 2, IN, {VAR(0), 3}},
    {"img", F64, 2, IN, {VAR(0), 2}},
    {"k", F64, 1, FLAT, {4}},
    {"R", F64, 2, OUT, {3, 3}},
    {"t", F64, 1, OUT | FLAT, {3}},
    {"res", F64, 1, OUT, {VAR(0)}},
    {"info", F64, 2, OUT, {6, 6}},
}};

PyObject *refine(PyObject *self, PyObject *args)
{
    PyObject *o[7];
    int iterations;
    Args a;
    if (!PyArg_ParseTuple(args, "OOOOOiOO", &o[0], &o[1], &o[2], &o[3], &o[4], &iterations, &o[5], &o[6])
        || !acquire(&REFINE, o, &a) || !check_intrinsics(&a, 2)
        || !check_count(&a, "iterations", iterations, 0, MAX_ITERATIONS))
        return NULL;
    int done = gauss_newton(cdbl(&a, 0), cdbl(&a, 1), a.var[0], cdbl(&a, 2), dbl(&a, 3), dbl(&a, 4), iterations,
                            dbl(&a, 5), dbl(&a, 6));
    release(&a);
    return PyLong_FromLong(done);
}

/* ippe_square(ideal (n,4,2), k (fx, fy, cx, cy), size, R (n,2,3,3) out, t (n,2,3) out, err (n,2) out):
 * both IPPE poses of each quad, best reprojection first (NaN where the square is degenerate) */
static const Spec IPPE_SQUARE = {"ippe_square", "n", 5, {
    {"ideal", F64, 3, FLAT, {VAR(0), 4, 2}},
    {"k", F64, 1, FLAT, {4}},
    {"R", F64, 4, OUT, {VAR(0), 2, 3, 3}},
    {"t", F64, 3, OUT, {VAR(0), 2, 3}},
    {"err", F64, 2, OUT, {VAR(0), 2}},
}};

PyObject *ippe_square(PyObject *self, PyObject *args)
{
    PyObject *o[5];
    double size;
    Args a;
    if (!PyArg_ParseTuple(args, "OOdOOO", &o[0], &o[1], &size, &o[2], &o[3], &o[4]) || !acquire(&IPPE_SQUARE, o, &a)
        || !check_intrinsics(&a, 1) || !check_range(&a, "size", size, 1e-9, 1e9))
        return NULL;
    const double *q = cdbl(&a, 0), *k = cdbl(&a, 1);
    double *R = dbl(&a, 2), *t = dbl(&a, 3), *e = dbl(&a, 4);
    for (Py_ssize_t i = 0; i < a.var[0]; i++)
        ippe_one(q + 8 * i, k, size, R + 18 * i, t + 6 * i, e + 2 * i);
    release(&a);
    Py_RETURN_NONE;
}

/* flat_fits(ideal (4,2), k, size, face_R (3,3), face_c (3,), obj (4,3), max_view_cos, iterations, R (2,3,3),
 *           t (2,3), res (2,4), info (2,6,6), ok (2,) uint8): the reference's two candidates from one flat
 * face (ReferenceTracker._candidates and _fit): both IPPE poses carried to the object frame, each that
 * faces the camera within the view limit refined `iterations` Gauss-Newton steps over the face's
 * corners; ok[i] when pose i faces the camera. Returns 2, or 0 when IPPE did not give two finite poses
 * (the caller's cv2 path). */
static const Spec FLAT_FITS = {"flat_fits", "", 10, {
    {"ideal", F64, 2, FLAT, {4, 2}},
    {"k", F64, 1, FLAT, {4}},
    {"face_R", F64, 2, FLAT, {3, 3}},
    {"face_c", F64, 1, FLAT, {3}},
    {"obj", F64, 2, FLAT, {4, 3}},
    {"R", F64, 3, OUT, {2, 3, 3}},
    {"t", F64, 2, OUT, {2, 3}},
    {"res", F64, 2, OUT, {2, 4}},
    {"info", F64, 3, OUT, {2, 6, 6}},
    {"ok", U8, 1, OUT, {2}},
}};

PyObject *flat_fits(PyObject *self, PyObject *args)
{
    PyObject *o[10];
    double size, max_view_cos;
    int iterations;
    Args a;
    if (!PyArg_ParseTuple(args, "OOdOOOdiOOOOO", &o[0], &o[1], &size, &o[2], &o[3], &o[4], &max_view_cos, &iterations,
                          &o[5], &o[6], &o[7], &o[8], &o[9])
        || !acquire(&FLAT_FITS, o, &a) || !check_intrinsics(&a, 1) || !check_range(&a, "size", size, 1e-9, 1e9)
        || !check_finite(&a, "max_view_cos", max_view_cos)
        || !check_count(&a, "iterations", iterations, 0, MAX_ITERATIONS))
        return NULL;
    const double *uv = cdbl(&a, 0), *k = cdbl(&a, 1), *FR = cdbl(&a, 2), *fc = cdbl(&a, 3), *X = cdbl(&a, 4);
    double *R = dbl(&a, 5), *t = dbl(&a, 6), *res = dbl(&a, 7), *info = dbl(&a, 8);
    unsigned char *ok = u8(&a, 9);
    double Rm[18], tm[6], err[2];
    ok[0] = ok[1] = 0;
    long finite = carried_ippe(uv, k, size, FR, fc, R, t, err, Rm, tm) ? 2 : 0;  /* else the caller's cv2 path */
    for (int i = 0; i < finite; i++) {
        double *Ri = R + 9 * i, *ti = t + 3 * i;
        /* the face's outward normal (the marker's z) against its line of sight (pose.view_angle_deg) */
        const double *m = Rm + 9 * i, *c = tm + 3 * i;
        double dist = sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        double cosv = -(m[2] * c[0] + m[5] * c[1] + m[8] * c[2]) / (dist > 0.0 ? dist : 1.0);
        if (!(cosv > max_view_cos))
            continue;
        gauss_newton(X, uv, 4, k, Ri, ti, iterations, res + 4 * i, info + 36 * i);
        ok[i] = 1;
    }
    release(&a);
    return PyLong_FromLong(finite);
}
