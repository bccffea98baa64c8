/* The per-frame arithmetic of vision/edges.py and vision/pose.py, compiled.
 *
 * Every face of every frame goes through EdgeProfiles.measure and EdgeFit three times. In numpy
 * that is ~60 array calls a pass, and on a Cortex-A53 the calls, not the arithmetic, are the cost
 * (1.3 ms a frame for seven faces on one x86 core). These functions do the very same arithmetic
 * in one call each; edges.py falls back to its numpy code when this module was not built, and
 * tests/test_edges.py holds the two to each other. `refine` is the Gauss-Newton pose refinement
 * cv2.solvePnPRefineLM does: a bracelet's 8 corners cost 52-76 us there (~23 us an iteration) and
 * 5 us here, called from Python (tests/test_pose_tracked.py holds the two to each other).
 * `one_face` and `bracelet_search` are PoseSolver._bracelet's candidate paths (IPPE per face, the
 * scores, the choice, the refinement) in one call each: in Python, dozens of small numpy calls, a
 * bracelet's solve took 83-192 us, through them 25-80 (medians on bench/bench_speed.py's frames; the
 * same test file holds them to Python's).
 *
 * Buffers only (no numpy headers): the caller passes C-contiguous float64 arrays and allocates
 * the outputs.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static double sample(const unsigned char *img, Py_ssize_t stride, Py_ssize_t w, Py_ssize_t h, double x, double y)
{
    /* bilinear, with the pixel indices clamped to the frame (cv2.BORDER_REPLICATE) */
    if (x != x || y != y)
        return NAN;  /* a degenerate quad's profile: no value (and no NaN cast to an integer) */
    /* clamped before the cast (a double beyond the integer's range is undefined behaviour); the
     * taps of any x < 0 or x > w - 1 are the border pixel either way */
    x = x < -1.0 ? -1.0 : (x > (double)w ? (double)w : x);
    y = y < -1.0 ? -1.0 : (y > (double)h ? (double)h : y);
    /* floor by conversion: without SSE4.1 (x86-64's baseline) floor() is a library call */
    Py_ssize_t x0 = (Py_ssize_t)x, y0 = (Py_ssize_t)y;
    x0 -= x < (double)x0;
    y0 -= y < (double)y0;
    double ax = x - (double)x0, ay = y - (double)y0;
    Py_ssize_t x1 = x0 + 1, y1 = y0 + 1;
    if (x0 < 0) x0 = 0; else if (x0 >= w) x0 = w - 1;
    if (x1 < 0) x1 = 0; else if (x1 >= w) x1 = w - 1;
    if (y0 < 0) y0 = 0; else if (y0 >= h) y0 = h - 1;
    if (y1 < 0) y1 = 0; else if (y1 >= h) y1 = h - 1;
    const unsigned char *r0 = img + y0 * stride, *r1 = img + y1 * stride;
    double top = r0[x0] + ax * (r0[x1] - r0[x0]);
    double bottom = r1[x0] + ax * (r1[x1] - r1[x0]);
    return top + ay * (bottom - top);
}

typedef struct {
    const float *table;  /* (rows, cols, 2) displacement, NULL: no lens */
    Py_ssize_t rows, cols;
    double pad, step;
    double inv_step;  /* 1 / step when that is exact (a power of two, LensMap's 2), else 0 */
} Lens;

static void lens_apply(const Lens *lens, double *x, double *y)
{
    /* pts += the table's displacement, bilinear, clamped at the table's border (LensMap._lookup) */
    /* a product by an exact reciprocal is the quotient to the bit, and a division's latency was a
     * third of this function's, which every edge point of every pass goes through */
    double u, v;
    if (lens->inv_step != 0.0) {
        u = (*x + lens->pad) * lens->inv_step;
        v = (*y + lens->pad) * lens->inv_step;
    } else {
        u = (*x + lens->pad) / lens->step;
        v = (*y + lens->pad) / lens->step;
    }
    if (u != u || v != v)
        return;  /* NaN stays NaN */
    u = u < -1.0 ? -1.0 : (u > (double)lens->cols ? (double)lens->cols : u);
    v = v < -1.0 ? -1.0 : (v > (double)lens->rows ? (double)lens->rows : v);
    Py_ssize_t u0 = (Py_ssize_t)u, v0 = (Py_ssize_t)v;
    u0 -= u < (double)u0;
    v0 -= v < (double)v0;
    double au = u - (double)u0, av = v - (double)v0;
    Py_ssize_t u1 = u0 + 1, v1 = v0 + 1;
    if (u0 < 0) u0 = 0; else if (u0 >= lens->cols) u0 = lens->cols - 1;
    if (u1 < 0) u1 = 0; else if (u1 >= lens->cols) u1 = lens->cols - 1;
    if (v0 < 0) v0 = 0; else if (v0 >= lens->rows) v0 = lens->rows - 1;
    if (v1 < 0) v1 = 0; else if (v1 >= lens->rows) v1 = lens->rows - 1;
    const float *t = lens->table;
    for (int c = 0; c < 2; c++) {
        double a = t[(v0 * lens->cols + u0) * 2 + c], b = t[(v0 * lens->cols + u1) * 2 + c];
        double d = t[(v1 * lens->cols + u0) * 2 + c], e = t[(v1 * lens->cols + u1) * 2 + c];
        double top = a + au * (b - a), bottom = d + au * (e - d);
        if (c == 0) *x += top + av * (bottom - top); else *y += top + av * (bottom - top);
    }
}

static void lens_points(const Lens *lens, double *pts, Py_ssize_t count)
{
    /* `count` points (x, y) moved in place by the lens table (none: left as they are) */
    if (lens->table)
        for (Py_ssize_t i = 0; i < count; i++)
            lens_apply(lens, pts + 2 * i, pts + 2 * i + 1);
}

static void matmul(const double *A, const double *B, double *C, int n, int m, int p)
{
    /* C (n x p) = A (n x m) B (m x p), row-major */
    for (int r = 0; r < n; r++)
        for (int c = 0; c < p; c++) {
            double acc = 0.0;
            for (int l = 0; l < m; l++)
                acc += A[m * r + l] * B[p * l + c];
            C[p * r + c] = acc;
        }
}

static void transpose(const double *A, double *T, int n, int m)
{
    /* T (m x n) = Aᵀ, A (n x m) row-major */
    for (int r = 0; r < n; r++)
        for (int c = 0; c < m; c++)
            T[n * c + r] = A[m * r + c];
}

static void rigid(const double *R, const double *t, const double *x, double *out)
{
    /* out = R x + t (t NULL: R x alone), R row-major */
    for (int r = 0; r < 3; r++)
        out[r] = R[3 * r] * x[0] + R[3 * r + 1] * x[1] + R[3 * r + 2] * x[2] + (t ? t[r] : 0.0);
}

static int get_lens(PyObject *obj, double pad, double step, Py_buffer *view, Lens *lens)
{
    lens->table = NULL;
    lens->pad = pad;
    lens->step = step;
    int e;
    lens->inv_step = frexp(step, &e) == 0.5 ? 1.0 / step : 0.0;
    if (obj == Py_None)
        return 0;
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_ND) < 0)
        return -1;
    if (view->ndim != 3 || view->itemsize != 4 || view->shape[2] != 2 || view->shape[0] < 1 || view->shape[1] < 1) {
        PyBuffer_Release(view);
        PyErr_SetString(PyExc_ValueError, "lens table: (rows, cols, 2) float32");
        return -1;
    }
    lens->table = (const float *)view->buf;
    lens->rows = view->shape[0];
    lens->cols = view->shape[1];
    return 1;
}

/* lookup(table, pad, step, pts): pts (..., 2) float64 moved in place by LensMap's table */
static PyObject *lookup(PyObject *self, PyObject *args)
{
    PyObject *o_table, *o_pts;
    double pad, step;
    if (!PyArg_ParseTuple(args, "OddO", &o_table, &pad, &step, &o_pts))
        return NULL;
    Py_buffer tv, pv;
    Lens lens;
    int have = get_lens(o_table, pad, step, &tv, &lens);
    if (have < 0)
        return NULL;
    if (PyObject_GetBuffer(o_pts, &pv, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) < 0 || pv.itemsize != 8) {
        if (have) PyBuffer_Release(&tv);
        if (!PyErr_Occurred()) { PyBuffer_Release(&pv); PyErr_SetString(PyExc_ValueError, "pts: float64"); }
        return NULL;
    }
    lens_points(&lens, (double *)pv.buf, pv.len / 16);
    PyBuffer_Release(&pv);
    if (have) PyBuffer_Release(&tv);
    Py_RETURN_NONE;
}

static double select_kth_hoare(double *v, Py_ssize_t n, Py_ssize_t k)
{
    /* the k-th smallest of v (v is reordered): Hoare's quickselect. Kept for values with a NaN,
     * which select_kth's partitions cannot order (median() sends those here, as before) */
    Py_ssize_t lo = 0, hi = n - 1;
    while (lo < hi) {
        double pivot = v[(lo + hi) / 2];
        Py_ssize_t i = lo, j = hi;
        while (i <= j) {
            while (v[i] < pivot) i++;
            while (v[j] > pivot) j--;
            if (i <= j) {
                double t = v[i]; v[i] = v[j]; v[j] = t;
                i++;
                j--;
            }
        }
        if (k <= j) hi = j;
        else if (k >= i) lo = i;
        else break;
    }
    return v[k];
}

#define SELECT_SMALL 6  /* a range this short is insertion-sorted */

static double select_kth(double *v, Py_ssize_t n, Py_ssize_t k)
{
    /* the k-th smallest of v, no NaN among them (v is reordered; everything left of k ends no larger
     * than v[k], as after Hoare's). Each partition is branchless -- every element swapped into place
     * by a conditional step, below the pivot first, then equal to it -- because the data-dependent
     * branches of Hoare's mispredicted on every other element: medians of 12 edge distances and 48
     * levels were a fifth of the re-find's kernel time, and this takes 0.55x (12) to 0.3x (48) of it */
    Py_ssize_t lo = 0, hi = n;
    while (hi - lo > SELECT_SMALL) {
        double a = v[lo], b = v[lo + (hi - lo) / 2], c = v[hi - 1];
        double below = a < b ? a : b, above = a < b ? b : a;
        double pivot = c < below ? below : (c > above ? above : c);  /* the median of three: one of v */
        Py_ssize_t s = lo;
        for (Py_ssize_t i = lo; i < hi; i++) {
            double x = v[i];
            Py_ssize_t lt = x < pivot;
            v[i] = v[s];
            v[s] = x;
            s += lt;
        }
        if (k < s) {
            hi = s;
            continue;
        }
        Py_ssize_t e = s;  /* [s, e): equal to the pivot, at least the pivot itself */
        for (Py_ssize_t i = s; i < hi; i++) {
            double x = v[i];
            Py_ssize_t le = x <= pivot;
            v[i] = v[e];
            v[e] = x;
            e += le;
        }
        if (k < e)
            return pivot;
        lo = e;
    }
    for (Py_ssize_t i = lo + 1; i < hi; i++) {
        double x = v[i];
        Py_ssize_t j = i;
        while (j > lo && v[j - 1] > x) {
            v[j] = v[j - 1];
            j--;
        }
        v[j] = x;
    }
    return v[k];
}

static double upper_median(double *v, Py_ssize_t n)
{
    /* the element np.partition(v, n // 2)[n // 2] gives: NaNs sort last there, so the k-th of the
     * finite values, or NaN when there are no more than k of them */
    Py_ssize_t f = 0, k = n / 2;
    for (Py_ssize_t i = 0; i < n; i++)
        if (v[i] == v[i])
            v[f++] = v[i];
    return k < f ? select_kth(v, f, k) : NAN;
}

static double median(double *v, Py_ssize_t n)
{
    /* np.median of finite values (v is reordered): the middle one, or the mean of the two middle ones.
     * After select_kth nothing left of k is larger than v[k], so the lower middle is the largest
     * there (qsort here was 7 % of a frame's edge work) */
    Py_ssize_t k = n / 2;
    int finite = 1;
    for (Py_ssize_t i = 0; i < n; i++)
        finite &= v[i] == v[i];
    double upper = finite ? select_kth(v, n, k) : select_kth_hoare(v, n, k);
    if (n % 2)
        return upper;
    double lower = v[0];
    for (Py_ssize_t i = 1; i < k; i++)
        lower = v[i] > lower ? v[i] : lower;
    return 0.5 * (lower + upper);
}

static int get(PyObject *obj, Py_buffer *view, int flags, Py_ssize_t itemsize, Py_ssize_t count, const char *what)
{
    if (PyObject_GetBuffer(obj, view, flags) < 0)
        return -1;
    if (view->itemsize != itemsize || (count >= 0 && view->len != count * itemsize)) {
        PyErr_Format(PyExc_ValueError, "%s: wrong size or type", what);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

typedef struct {
    const unsigned char *img;
    Py_ssize_t w, h, stride;
} Image;

typedef struct {
    const double *along, *across;
    Py_ssize_t m, p;
    double halfwidth_q, max_half, plateau_min_q, min_contrast, max_offset;
    int cells;
    int plane;  /* big markers' levels: 1 a plane over the marker (plane_levels), 0 one median level */
} Profiles;

static void release_all(Py_buffer *views, int count)
{
    for (int i = 0; i < count; i++)
        PyBuffer_Release(&views[i]);
}

static int get_all(PyObject **objs, Py_buffer *views, const int *writable, int count)
{
    /* C-contiguous buffers of every object, or none (and an exception) */
    for (int i = 0; i < count; i++) {
        if (PyObject_GetBuffer(objs[i], &views[i], PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable[i] ? PyBUF_WRITABLE : 0)) < 0) {
            release_all(views, i);
            return 0;
        }
    }
    return 1;
}

static int get_gray(PyObject *obj, Py_buffer *view, Image *im)
{
    /* a 2-d uint8 frame whose rows are contiguous (a camera's Y plane may pad them) */
    if (PyObject_GetBuffer(obj, view, PyBUF_STRIDED_RO) < 0)
        return 0;
    if (view->ndim != 2 || view->itemsize != 1 || view->strides[1] != 1) {
        PyBuffer_Release(view);
        PyErr_SetString(PyExc_ValueError, "gray: a 2-d uint8 image with contiguous rows");
        return 0;
    }
    im->img = (const unsigned char *)view->buf;
    im->w = view->shape[1];
    im->h = view->shape[0];
    im->stride = view->strides[0];
    return 1;
}

static int check_sizes(Py_buffer *v, const Py_ssize_t *bytes, int count, const char *what)
{
    for (int i = 0; i < count; i++)
        if (bytes[i] >= 0 && v[i].len != bytes[i]) {
            PyErr_Format(PyExc_ValueError, "%s: argument %d has %zd bytes, not %zd", what, i, v[i].len, bytes[i]);
            return 0;
        }
    return 1;
}

static int sized(Py_buffer *v, const Py_ssize_t *bytes, int count, const char *what)
{
    /* check_sizes, and on a mismatch every view released (the caller returns NULL) */
    if (check_sizes(v, bytes, count, what))
        return 1;
    release_all(v, count);
    return 0;
}

#define PLANE_REJECT 3.0  /* robust sigmas */
#define PLANE_MIN_LIMIT 0.5  /* grey levels */

static int solve3(double *A, double *b)
{
    /* A x = b in place (b <- x) for a 3x3 system, Cramer's rule; 0 when (nearly) singular */
    double d = A[0] * (A[4] * A[8] - A[5] * A[7]) - A[1] * (A[3] * A[8] - A[5] * A[6]) + A[2] * (A[3] * A[7] - A[4] * A[6]);
    if (!(fabs(d) > 1e-12))
        return 0;
    double x0 = (b[0] * (A[4] * A[8] - A[5] * A[7]) - A[1] * (b[1] * A[8] - A[5] * b[2]) + A[2] * (b[1] * A[7] - A[4] * b[2])) / d;
    double x1 = (A[0] * (b[1] * A[8] - A[5] * b[2]) - b[0] * (A[3] * A[8] - A[5] * A[6]) + A[2] * (A[3] * b[2] - b[1] * A[6])) / d;
    double x2 = (A[0] * (A[4] * b[2] - b[1] * A[7]) - A[1] * (A[3] * b[2] - b[1] * A[6]) + b[0] * (A[3] * A[7] - A[4] * A[6])) / d;
    b[0] = x0; b[1] = x1; b[2] = x2;
    return 1;
}

static void plane_levels(double *v, const double *x, const double *y, Py_ssize_t n, double *tmp)
{
    /* v (n levels at (x, y)) <- a plane through them, robustly: twice the values within PLANE_REJECT
     * robust sigmas (1.4826 x the median absolute residual) of the last estimate (first their median,
     * then the plane) are fitted by least squares. A dark stripe along one edge (a quarter of the values)
     * stands out of the median and is left out; light falling off across the marker is followed. Left
     * as it is when a value is NaN (a degenerate quad) or the values kept pin no plane down. */
    for (Py_ssize_t i = 0; i < n; i++)
        if (v[i] != v[i])
            return;
    memcpy(tmp, v, sizeof(double) * (size_t)n);
    double coef[3] = {upper_median(tmp, n), 0.0, 0.0};
    for (int round = 0; round < 2; round++) {
        for (Py_ssize_t i = 0; i < n; i++)
            tmp[i] = fabs(v[i] - (coef[0] + coef[1] * x[i] + coef[2] * y[i]));
        double limit = PLANE_REJECT * 1.4826 * upper_median(tmp, n);
        limit = limit > PLANE_MIN_LIMIT ? limit : PLANE_MIN_LIMIT;
        double A[9] = {0}, b[3] = {0};
        for (Py_ssize_t i = 0; i < n; i++) {
            if (!(fabs(v[i] - (coef[0] + coef[1] * x[i] + coef[2] * y[i])) <= limit))
                continue;
            double f[3] = {1.0, x[i], y[i]};
            for (int a = 0; a < 3; a++) {
                b[a] += f[a] * v[i];
                for (int c = 0; c < 3; c++)
                    A[3 * a + c] += f[a] * f[c];
            }
        }
        if (!solve3(A, b))
            return;
        coef[0] = b[0]; coef[1] = b[1]; coef[2] = b[2];
    }
    for (Py_ssize_t i = 0; i < n; i++)
        v[i] = coef[0] + coef[1] * x[i] + coef[2] * y[i];
}

static void quad_box(const double *c, double *x0, double *y0, double *x1, double *y1)
{
    /* the bounding box of a quad's four corners (x, y) */
    *x0 = *x1 = c[0];
    *y0 = *y1 = c[1];
    for (int k = 1; k < 4; k++) {
        *x0 = c[2 * k] < *x0 ? c[2 * k] : *x0;
        *x1 = c[2 * k] > *x1 ? c[2 * k] : *x1;
        *y0 = c[2 * k + 1] < *y0 ? c[2 * k + 1] : *y0;
        *y1 = c[2 * k + 1] > *y1 ? c[2 * k + 1] : *y1;
    }
}

static inline double sample_fixed(const unsigned char *img, Py_ssize_t stride, long long X, long long Y)
{
    /* bilinear at (X, Y) / 65536 with its four taps inside the frame: the weights in 16-bit fixed
     * point (1/65536 px; cv2.remap's are 1/32), integer arithmetic only */
    long long ax = X & 0xFFFF, ay = Y & 0xFFFF;
    const unsigned char *r0 = img + (Y >> 16) * stride + (X >> 16), *r1 = r0 + stride;
    long long top = ((long long)r0[0] << 16) + ax * (r0[1] - r0[0]);
    long long bottom = ((long long)r1[0] << 16) + ax * (r1[1] - r1[0]);
    return (double)((top << 16) + ay * (bottom - top)) * (1.0 / 4294967296.0);
}

static void prefetch_face(const Image *im, const double *c, double margin)
{
    /* a hint for every cache line of the face's bounding box grown by `margin` pixels */
    double x0, x1, y0, y1;
    quad_box(c, &x0, &y0, &x1, &y1);
    if (!(x0 == x0 && x1 == x1 && y0 == y0 && y1 == y1))
        return;
    x0 -= margin + 1.0; y0 -= margin + 1.0; x1 += margin + 1.0; y1 += margin + 1.0;
    if (x0 < 0.0) x0 = 0.0;
    if (y0 < 0.0) y0 = 0.0;
    if (x1 > (double)(im->w - 1)) x1 = (double)(im->w - 1);
    if (y1 > (double)(im->h - 1)) y1 = (double)(im->h - 1);
    if (x1 < x0 || y1 < y0)
        return;
    Py_ssize_t a = (Py_ssize_t)x0, b = (Py_ssize_t)x1;
    for (Py_ssize_t y = (Py_ssize_t)y0; y <= (Py_ssize_t)y1; y++) {
        const unsigned char *row = im->img + y * im->stride;
        for (Py_ssize_t x = a & ~(Py_ssize_t)63; x <= b; x += 64)
            __builtin_prefetch(row + x);
    }
}

static int measure_faces(const Image *im, const double *q, Py_ssize_t n, const Profiles *pr, const Lens *lens_p,
                         double *out, unsigned char *ok)
{
    /* EdgeProfiles.measure: edge points (n, 4, m, 2, through the lens when it has a table) and their usability */
    const unsigned char *img = im->img;
    Py_ssize_t w = im->w, h = im->h, stride = im->stride, m = pr->m, p = pr->p;
    const double *t = pr->along, *s = pr->across;
    double halfwidth_q = pr->halfwidth_q, max_half = pr->max_half, plateau_min_q = pr->plateau_min_q;
    double min_contrast = pr->min_contrast, max_offset = pr->max_offset;
    int cells = pr->cells;
    Lens lens = *lens_p;
    Py_ssize_t kq = p / 6 > 2 ? p / 6 : 2;  /* the wrappers ensure p >= 2 and m >= 1 */
    double ds = s[1] - s[0];
    double smin = s[0], smax = s[0];  /* the samples' extremes bound the profile (s need not be sorted) */
    int uniform = 1;  /* evenly spaced (to a billionth of the spacing): the samples can be stepped */
    for (Py_ssize_t a = 1; a < p; a++) {
        if (s[a] < smin) smin = s[a];
        if (s[a] > smax) smax = s[a];
        uniform &= fabs(s[a] - (s[0] + (double)a * ds)) <= 1e-9 * fabs(ds);
    }
    double *prof = (double *)malloc(sizeof(double) * (size_t)(4 * m * (p + 6)));
    if (!prof)
        return 0;
    double *dark = prof + 4 * m * p, *bright = dark + 4 * m, *sorted = bright + 4 * m;
    /* A frame straight from the camera is in no cache: each profile's first read of a row waits on
     * memory, one row after another. Asking for every row the faces span first lets those reads
     * overlap. */
    for (Py_ssize_t i = 0; i < n; i++)
        prefetch_face(im, q + 8 * i, max_half);
    for (Py_ssize_t i = 0; i < n; i++) {
        const double *c = q + 8 * i;
        double ex[4], ey[4], len[4], nx[4], ny[4], half[4];
        for (int k = 0; k < 4; k++) {
            int k1 = (k + 1) % 4;
            ex[k] = c[2 * k1] - c[2 * k];
            ey[k] = c[2 * k1 + 1] - c[2 * k + 1];
            len[k] = sqrt(ex[k] * ex[k] + ey[k] * ey[k]);
        }
        double d1x = c[4] - c[0], d1y = c[5] - c[1], d2x = c[6] - c[2], d2y = c[7] - c[3];
        double sign = (d1x * d2y - d1y * d2x < 0) ? -1.0 : 1.0;
        double qmin = INFINITY;
        for (int k = 0; k < 4; k++) {
            double turn = sign / len[k];
            nx[k] = ey[k] * turn;
            ny[k] = -ex[k] * turn;
            double qk = (len[(k + 3) % 4] + len[(k + 1) % 4]) * (0.5 / cells);
            if (qk < qmin) qmin = qk;
            double hk = halfwidth_q * qk;
            half[k] = hk < 1.5 ? 1.5 : (hk > max_half ? max_half : hk);
        }
        for (int k = 0; k < 4; k++) {
            for (Py_ssize_t j = 0; j < m; j++) {
                double fx = c[2 * k] + ex[k] * t[j], fy = c[2 * k + 1] + ey[k] * t[j];
                double *v = prof + (k * m + j) * p;
                double x0 = fx + nx[k] * half[k] * smin, y0 = fy + ny[k] * half[k] * smin;
                double x1 = fx + nx[k] * half[k] * smax, y1 = fy + ny[k] * half[k] * smax;
                if (x0 >= 0.0 && x1 >= 0.0 && y0 >= 0.0 && y1 >= 0.0 && x0 < w - 1 && x1 < w - 1 && y0 < h - 1
                    && y1 < h - 1) {
                    /* the whole profile inside the frame: no clamping (sample_fixed) */
                    double sx = nx[k] * half[k] * 65536.0, sy = ny[k] * half[k] * 65536.0;
                    double bx = fx * 65536.0, by = fy * 65536.0;
                    /* evenly spaced samples (linspace, as every caller's): stepped in fixed point,
                     * a 65536th of a pixel off at most per step, where a multiply and a conversion
                     * per coordinate and sample were a fifth of the pass */
                    long long X0 = (long long)(bx + sx * s[0]), Y0 = (long long)(by + sy * s[0]);
                    long long dX = (long long)(sx * ds), dY = (long long)(sy * ds);
                    for (Py_ssize_t a = 0; a < p; a++) {
                        long long X = uniform ? X0 + a * dX : (long long)(bx + sx * s[a]);
                        long long Y = uniform ? Y0 + a * dY : (long long)(by + sy * s[a]);
                        v[a] = sample_fixed(img, stride, X, Y);
                    }
                } else {
                    for (Py_ssize_t a = 0; a < p; a++)
                        v[a] = sample(img, stride, w, h, fx + nx[k] * half[k] * s[a], fy + ny[k] * half[k] * s[a]);
                }
                double dk = 0.0, bk = 0.0;
                for (Py_ssize_t a = 0; a < kq; a++) {
                    dk += v[a];
                    bk += v[p - kq + a];
                }
                dark[k * m + j] = dk / kq;
                bright[k * m + j] = bk / kq;
            }
        }
        if (qmin >= plateau_min_q && pr->plane) {
            /* the marker's levels as a plane over it (dark and bright apart), fitted robustly to every
             * profile's ends: a code cell or a sleeve next to a few profiles cannot shift their edges,
             * and light falling off across a big marker no longer does (one level for the whole marker) */
            double *fx = sorted + 4 * m, *fy = fx + 4 * m;  /* the profiles' feet, about the centre, in sides */
            double cx = 0.25 * (c[0] + c[2] + c[4] + c[6]), cy = 0.25 * (c[1] + c[3] + c[5] + c[7]);
            double scale = 4.0 / (len[0] + len[1] + len[2] + len[3] + 1e-9);
            for (int k = 0; k < 4; k++)
                for (Py_ssize_t j = 0; j < m; j++) {
                    fx[k * m + j] = (c[2 * k] + ex[k] * t[j] - cx) * scale;
                    fy[k * m + j] = (c[2 * k + 1] + ey[k] * t[j] - cy) * scale;
                }
            plane_levels(dark, fx, fy, 4 * m, sorted);
            plane_levels(bright, fx, fy, 4 * m, sorted);
        } else if (qmin >= plateau_min_q) {
            /* one median level for the whole marker: cheaper, for the passes that only bring corners near */
            memcpy(sorted, dark, sizeof(double) * 4 * m);
            double dm = upper_median(sorted, 4 * m);
            memcpy(sorted, bright, sizeof(double) * 4 * m);
            double bm = upper_median(sorted, 4 * m);
            for (Py_ssize_t j = 0; j < 4 * m; j++) {
                dark[j] = dm;
                bright[j] = bm;
            }
        }
        for (int k = 0; k < 4; k++) {
            for (Py_ssize_t j = 0; j < m; j++) {
                Py_ssize_t e = k * m + j;
                const double *v = prof + e * p;
                double contrast = bright[e] - dark[e];
                double inv = 1.0 / (contrast > 1e-6 ? contrast : 1.0);
                /* the trapezoid rule: every sample, less half of the two ends after the loop (no branch in it) */
                double area = 0.0, d0 = dark[e];
                for (Py_ssize_t a = 0; a < p; a++) {
                    double f = (v[a] - d0) * inv;
                    f = f < 0.0 ? 0.0 : f;
                    area += f > 1.0 ? 1.0 : f;
                }
                double f0 = (v[0] - d0) * inv, f1 = (v[p - 1] - d0) * inv;
                f0 = f0 < 0.0 ? 0.0 : (f0 > 1.0 ? 1.0 : f0);
                f1 = f1 < 0.0 ? 0.0 : (f1 > 1.0 ? 1.0 : f1);
                area -= 0.5 * (f0 + f1);
                double offset = 1.0 - area * ds;
                double shift = offset * half[k];
                Py_ssize_t o = ((i * 4 + k) * m + j);
                out[2 * o] = c[2 * k] + ex[k] * t[j] + nx[k] * shift;
                out[2 * o + 1] = c[2 * k + 1] + ey[k] * t[j] + ny[k] * shift;
                if (lens.table)
                    lens_apply(&lens, out + 2 * o, out + 2 * o + 1);
                ok[o] = (contrast > min_contrast) && (fabs(offset) < max_offset);
            }
        }
    }
    free(prof);
    return 1;
}

/* measure(gray, quads, along, across, halfwidth_q, max_half_px, cells, plateau_min_q, min_contrast,
 *         max_offset, to_ideal, pad, step, out_pts, out_good, plane): EdgeProfiles.measure */
static PyObject *measure(PyObject *self, PyObject *args)
{
    PyObject *o_gray, *o_table, *o[6];  /* quads along across | pts good */
    double halfwidth_q, max_half, plateau_min_q, min_contrast, max_offset, pad, step;
    int cells, plane;
    if (!PyArg_ParseTuple(args, "OOOOddidddOddOOp", &o_gray, &o[0], &o[1], &o[2], &halfwidth_q, &max_half, &cells,
                          &plateau_min_q, &min_contrast, &max_offset, &o_table, &pad, &step, &o[3], &o[4], &plane))
        return NULL;
    static const int writable[5] = {0, 0, 0, 1, 1};
    Py_buffer gray, tv, v[5];
    Lens lens;
    Image im;
    int have = get_lens(o_table, pad, step, &tv, &lens);
    if (have < 0)
        return NULL;
    if (!get_gray(o_gray, &gray, &im)) {
        if (have) PyBuffer_Release(&tv);
        return NULL;
    }
    if (!get_all(o, v, writable, 5)) {
        PyBuffer_Release(&gray);
        if (have) PyBuffer_Release(&tv);
        return NULL;
    }
    Py_ssize_t n = v[0].len / 64, m = v[1].len / 8, p = v[2].len / 8;
    const Py_ssize_t bytes[5] = {-1, -1, -1, 64 * n * m, 4 * n * m};
    int fine = check_sizes(v, bytes, 5, "measure");
    if (fine && (m < 1 || p < 2)) {
        PyErr_SetString(PyExc_ValueError, "measure: at least 1 profile along an edge and 2 samples across");
        fine = 0;
    }
    if (fine) {
        Profiles pr = {(const double *)v[1].buf, (const double *)v[2].buf, m, p, halfwidth_q, max_half, plateau_min_q,
                       min_contrast, max_offset, cells, plane};
        Py_BEGIN_ALLOW_THREADS
        fine = measure_faces(&im, (const double *)v[0].buf, n, &pr, &lens, (double *)v[3].buf, (unsigned char *)v[4].buf);
        Py_END_ALLOW_THREADS
        if (!fine) PyErr_NoMemory();
    }
    release_all(v, 5);
    PyBuffer_Release(&gray);
    if (have) PyBuffer_Release(&tv);
    if (!fine)
        return NULL;
    Py_RETURN_NONE;
}

static void tls(const double *pts, const double *wt, Py_ssize_t m, double *cx, double *cy, double *dx, double *dy)
{
    /* weighted total-least-squares line: centroid and direction (the scatter's major axis) */
    double s0 = 0.0, sx = 0.0, sy = 0.0;
    for (Py_ssize_t j = 0; j < m; j++) {
        s0 += wt[j];
        sx += wt[j] * pts[2 * j];
        sy += wt[j] * pts[2 * j + 1];
    }
    if (s0 <= 1e-9) {  /* no usable point: the line through the first (as edges.py's moments give) */
        *cx = pts[0];
        *cy = pts[1];
    } else {
        *cx = sx / s0;
        *cy = sy / s0;
    }
    double sxx = 0.0, sxy = 0.0, syy = 0.0;
    for (Py_ssize_t j = 0; j < m; j++) {
        double x = pts[2 * j] - *cx, y = pts[2 * j + 1] - *cy;
        sxx += wt[j] * x * x;
        sxy += wt[j] * x * y;
        syy += wt[j] * y * y;
    }
    /* the major axis at theta = atan2(2 sxy, sxx - syy) / 2 (edges.fit_lines), by the half-angle
     * formulas: no atan2, cos and sin per edge (cos theta >= 0, as theta lies in (-pi/2, pi/2]) */
    double a = sxx - syy, b = 2.0 * sxy, r = sqrt(a * a + b * b);
    if (!(r > 0.0)) {
        *dx = r == r ? 1.0 : NAN;  /* no scatter: theta = 0; NaN stays NaN */
        *dy = r == r ? 0.0 : NAN;
        return;
    }
    double c = a / r;
    *dx = sqrt(0.5 * (1.0 + c));
    *dy = copysign(sqrt(0.5 * (1.0 - c)), b);
}

static int fit_edges(const double *P, const unsigned char *G, Py_ssize_t edges, Py_ssize_t m, double *C, double *D,
                     double *W, double *R)
{
    /* EdgeFit: a line through each edge's points, one round of outlier rejection, the kept points' distances */
    double *tmp = (double *)malloc(sizeof(double) * (size_t)m);
    if (!tmp)
        return 0;
    for (Py_ssize_t e = 0; e < edges; e++) {
        const double *p = P + e * m * 2;
        double *wt = W + e * m, *r = R + e * m;
        int all_good = 1;
        for (Py_ssize_t j = 0; j < m; j++) {
            wt[j] = G[e * m + j] ? 1.0 : 0.0;
            all_good &= G[e * m + j] != 0;
        }
        double cx, cy, dx, dy;
        tls(p, wt, m, &cx, &cy, &dx, &dy);
        for (Py_ssize_t j = 0; j < m; j++)
            tmp[j] = fabs((p[2 * j + 1] - cy) * dx - (p[2 * j] - cx) * dy);
        memcpy(r, tmp, sizeof(double) * (size_t)m);
        /* an edge with an unusable point keeps only points within 0.05 px (edges.py says why) */
        double med = all_good ? median(tmp, m) : 0.0;
        double limit = 3.0 * med > 0.05 ? 3.0 * med : 0.05;
        for (Py_ssize_t j = 0; j < m; j++)
            wt[j] = (r[j] <= limit) ? wt[j] : 0.0;
        tls(p, wt, m, &cx, &cy, &dx, &dy);
        for (Py_ssize_t j = 0; j < m; j++)
            r[j] = fabs((p[2 * j + 1] - cy) * dx - (p[2 * j] - cx) * dy);
        C[2 * e] = cx;
        C[2 * e + 1] = cy;
        D[2 * e] = dx;
        D[2 * e + 1] = dy;
    }
    free(tmp);
    return 1;
}

/* fit(pts, good, out_c, out_d, out_w, out_r): EdgeFit (lines through (n, 4, m, 2) edge points,
 * one round of outlier rejection at 3x the median distance, then the kept points' distances) */
static PyObject *fit(PyObject *self, PyObject *args)
{
    PyObject *o[6];
    if (!PyArg_ParseTuple(args, "OOOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5]))
        return NULL;
    static const int writable[6] = {0, 0, 1, 1, 1, 1};
    Py_buffer v[6];
    if (!get_all(o, v, writable, 6))
        return NULL;
    Py_ssize_t points = v[1].len, edges = v[2].len / 16, m = edges ? points / edges : 0;
    if (edges == 0 && points == 0) {  /* no faces: nothing to fit */
        release_all(v, 6);
        Py_RETURN_NONE;
    }
    const Py_ssize_t bytes[6] = {16 * points, -1, -1, 16 * edges, 8 * points, 8 * points};
    int fine = edges > 0 && m > 0 && points == edges * m && check_sizes(v, bytes, 6, "fit");
    if (fine) {
        Py_BEGIN_ALLOW_THREADS
        fine = fit_edges((const double *)v[0].buf, (const unsigned char *)v[1].buf, edges, m, (double *)v[2].buf,
                         (double *)v[3].buf, (double *)v[4].buf, (double *)v[5].buf);
        Py_END_ALLOW_THREADS
        if (!fine) PyErr_NoMemory();
    } else if (!PyErr_Occurred()) {
        PyErr_SetString(PyExc_ValueError, "fit: arrays of mismatched sizes");
    }
    release_all(v, 6);
    if (!fine)
        return NULL;
    Py_RETURN_NONE;
}

static void corners_of(const double *C, const double *D, const double *W, Py_ssize_t n, Py_ssize_t m, const double *F,
                       double *O)
{
    /* EdgeFit.corners */
    for (Py_ssize_t i = 0; i < n; i++) {
        double kept[4];
        for (int k = 0; k < 4; k++) {
            double sw = 0.0;
            for (Py_ssize_t j = 0; j < m; j++)
                sw += W[(i * 4 + k) * m + j];
            kept[k] = sw;
        }
        for (int k = 0; k < 4; k++) {
            int kp = (k + 3) % 4;
            const double *cp = C + (i * 4 + kp) * 2, *dp = D + (i * 4 + kp) * 2;
            const double *c = C + (i * 4 + k) * 2, *d = D + (i * 4 + k) * 2;
            double det = d[0] * dp[1] - dp[0] * d[1];
            double r0 = c[0] - cp[0], r1 = c[1] - cp[1];
            double u = (d[0] * r1 - r0 * d[1]) / (fabs(det) > 1e-9 ? det : 1.0);
            double *o = O + (i * 4 + k) * 2;
            if (kept[k] >= 4 && kept[kp] >= 4 && fabs(det) > 0.1) {
                o[0] = cp[0] + u * dp[0];
                o[1] = cp[1] + u * dp[1];
            } else {
                o[0] = F[(i * 4 + k) * 2];
                o[1] = F[(i * 4 + k) * 2 + 1];
            }
        }
    }
}

/* corners(c, d, w, fallback, out): EdgeFit.corners -- corner k where edges k-1 and k cross, when both
 * kept >= 4 points and are far from parallel, else the fallback's */
static PyObject *corners(PyObject *self, PyObject *args)
{
    PyObject *o[5];
    if (!PyArg_ParseTuple(args, "OOOOO", &o[0], &o[1], &o[2], &o[3], &o[4]))
        return NULL;
    static const int writable[5] = {0, 0, 0, 0, 1};
    Py_buffer v[5];
    if (!get_all(o, v, writable, 5))
        return NULL;
    Py_ssize_t n = v[0].len / 64, m = n ? v[2].len / (32 * n) : 0;
    if (n == 0) {  /* no faces */
        release_all(v, 5);
        Py_RETURN_NONE;
    }
    const Py_ssize_t bytes[5] = {-1, 64 * n, 32 * n * m, 64 * n, 64 * n};
    int fine = check_sizes(v, bytes, 5, "corners");
    if (fine)
        corners_of((const double *)v[0].buf, (const double *)v[1].buf, (const double *)v[2].buf, n, m,
                   (const double *)v[3].buf, (double *)v[4].buf);
    else if (!PyErr_Occurred())
        PyErr_SetString(PyExc_ValueError, "corners: no quads");
    release_all(v, 5);
    if (!fine)
        return NULL;
    Py_RETURN_NONE;
}

/* code(gray, quads, weights, expect, min_contrast, max_wrong, out): MarkerDetector.code_matches --
 * the cells under each quad (samples placed by the bilinear `weights` (S, 4) of its corners, S / cells
 * per cell) against the expected white (1) / black (0) cells (n, cells) */
static PyObject *code(PyObject *self, PyObject *args)
{
    PyObject *o_gray, *o_q, *o_wt, *o_e, *o_out;
    double min_contrast;
    int max_wrong;
    if (!PyArg_ParseTuple(args, "OOOOdiO", &o_gray, &o_q, &o_wt, &o_e, &min_contrast, &max_wrong, &o_out))
        return NULL;
    Py_buffer gray, bq, bw, be, bo;
    if (PyObject_GetBuffer(o_gray, &gray, PyBUF_STRIDED_RO) < 0)
        return NULL;
    if (gray.ndim != 2 || gray.itemsize != 1 || gray.strides[1] != 1) {
        PyBuffer_Release(&gray);
        PyErr_SetString(PyExc_ValueError, "gray: a 2-d uint8 image with contiguous rows");
        return NULL;
    }
    int bad = get(o_q, &bq, PyBUF_C_CONTIGUOUS, 8, -1, "quads") < 0;
    Py_ssize_t n = bad ? 0 : bq.len / 64;
    if (!bad && get(o_wt, &bw, PyBUF_C_CONTIGUOUS, 8, -1, "weights") < 0) { PyBuffer_Release(&bq); bad = 1; }
    Py_ssize_t S = bad ? 0 : bw.len / 32;
    if (!bad && get(o_e, &be, PyBUF_C_CONTIGUOUS, 1, -1, "expect") < 0) {
        PyBuffer_Release(&bq); PyBuffer_Release(&bw); bad = 1;
    }
    Py_ssize_t cells = (bad || n == 0) ? 1 : be.len / n;
    if (!bad && (cells <= 0 || S % cells || be.len != n * cells)) {
        PyBuffer_Release(&bq); PyBuffer_Release(&bw); PyBuffer_Release(&be);
        PyErr_SetString(PyExc_ValueError, "expect: (n, cells) with samples a whole number per cell");
        bad = 1;
    }
    if (!bad && get(o_out, &bo, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE, 1, n, "out") < 0) {
        PyBuffer_Release(&bq); PyBuffer_Release(&bw); PyBuffer_Release(&be); bad = 1;
    }
    if (bad) {
        PyBuffer_Release(&gray);
        return NULL;
    }
    const unsigned char *img = (const unsigned char *)gray.buf;
    Py_ssize_t h = gray.shape[0], w = gray.shape[1], stride = gray.strides[0];
    const double *Q = (const double *)bq.buf, *WT = (const double *)bw.buf;
    const unsigned char *E = (const unsigned char *)be.buf;
    unsigned char *O = (unsigned char *)bo.buf;
    Py_ssize_t per = cells ? S / cells : 1;
    double *cell = (double *)malloc(sizeof(double) * (size_t)(cells > 0 ? cells : 1));
    if (!cell) {
        PyBuffer_Release(&gray); PyBuffer_Release(&bq); PyBuffer_Release(&bw); PyBuffer_Release(&be);
        PyBuffer_Release(&bo);
        return PyErr_NoMemory();
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        const double *q = Q + 8 * i;
        const unsigned char *e = E + i * cells;
        double white = 0.0, black = 0.0;
        Py_ssize_t nw = 0, nb = 0;
        /* the samples lie inside the quad (convex weights): a quad inside the frame with a pixel to
         * spare is read without clamping, in 16-bit fixed point as measure_faces reads profiles
         * (sample()'s checks were two thirds of this call) */
        double x0, x1, y0, y1;
        quad_box(q, &x0, &y0, &x1, &y1);
        int inside = x0 >= 0.0 && y0 >= 0.0 && x1 < (double)(w - 1) && y1 < (double)(h - 1);
        for (Py_ssize_t c = 0; c < cells; c++) {
            double sum = 0.0;
            for (Py_ssize_t a = 0; a < per; a++) {
                const double *wt = WT + 4 * (c * per + a);
                double x = wt[0] * q[0] + wt[1] * q[2] + wt[2] * q[4] + wt[3] * q[6];
                double y = wt[0] * q[1] + wt[1] * q[3] + wt[2] * q[5] + wt[3] * q[7];
                if (inside) {
                    sum += sample_fixed(img, stride, (long long)(x * 65536.0), (long long)(y * 65536.0));
                } else {
                    sum += sample(img, stride, w, h, x, y);
                }
            }
            cell[c] = sum / per;
            if (e[c]) { white += cell[c]; nw++; } else { black += cell[c]; nb++; }
        }
        white /= nw > 0 ? nw : 1;
        black /= nb > 0 ? nb : 1;
        double mid = 0.5 * (white + black);
        int wrong = 0;
        for (Py_ssize_t c = 0; c < cells; c++)
            wrong += e[c] ? cell[c] < mid : cell[c] > mid;
        O[i] = nw > 0 && white - black >= min_contrast && wrong <= max_wrong;
    }
    free(cell);
    PyBuffer_Release(&gray); PyBuffer_Release(&bq); PyBuffer_Release(&bw); PyBuffer_Release(&be);
    PyBuffer_Release(&bo);
    Py_RETURN_NONE;
}

static void rodrigues(const double *w, double *R)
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

static int solve6(double *A, double *b)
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

static double cost_and_normal(const double *X, const double *U, Py_ssize_t n, const double *k, const double *R,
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

static int gauss_newton(const double *X, const double *U, Py_ssize_t n, const double *k, double *R, double *t,
                        int iterations, double *res, double *info);

/* refine(obj (n,3), img (n,2), k (fx, fy, cx, cy), R (3,3) in/out, t (3,) in/out, iterations, res (n,) out,
 * info (6,6) out): Gauss-Newton on the reprojection error (ideal pixels, no distortion), a step that
 * raises the error halved up to 4 times; returns the iterations run */
static PyObject *refine(PyObject *self, PyObject *args)
{
    PyObject *o_X, *o_U, *o_k, *o_R, *o_t, *o_res, *o_info;
    int iterations;
    if (!PyArg_ParseTuple(args, "OOOOOiOO", &o_X, &o_U, &o_k, &o_R, &o_t, &iterations, &o_res, &o_info))
        return NULL;
    Py_buffer bX, bU, bk, bR, bt, br, bi;
    if (get(o_X, &bX, PyBUF_C_CONTIGUOUS, 8, -1, "obj") < 0)
        return NULL;
    Py_ssize_t n = bX.len / 24;
    int bad = get(o_U, &bU, PyBUF_C_CONTIGUOUS, 8, 2 * n, "img") < 0;
    if (!bad && get(o_k, &bk, PyBUF_C_CONTIGUOUS, 8, 4, "k") < 0) { PyBuffer_Release(&bU); bad = 1; }
    if (!bad && get(o_R, &bR, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE, 8, 9, "R") < 0) {
        PyBuffer_Release(&bU); PyBuffer_Release(&bk); bad = 1;
    }
    if (!bad && get(o_t, &bt, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE, 8, 3, "t") < 0) {
        PyBuffer_Release(&bU); PyBuffer_Release(&bk); PyBuffer_Release(&bR); bad = 1;
    }
    if (!bad && get(o_res, &br, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE, 8, n, "res") < 0) {
        PyBuffer_Release(&bU); PyBuffer_Release(&bk); PyBuffer_Release(&bR); PyBuffer_Release(&bt); bad = 1;
    }
    if (!bad && get(o_info, &bi, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE, 8, 36, "info") < 0) {
        PyBuffer_Release(&bU); PyBuffer_Release(&bk); PyBuffer_Release(&bR); PyBuffer_Release(&bt);
        PyBuffer_Release(&br); bad = 1;
    }
    if (bad) {
        PyBuffer_Release(&bX);
        return NULL;
    }
    int done = gauss_newton((const double *)bX.buf, (const double *)bU.buf, n, (const double *)bk.buf, (double *)bR.buf,
                            (double *)bt.buf, iterations, (double *)br.buf, (double *)bi.buf);
    PyBuffer_Release(&bX); PyBuffer_Release(&bU); PyBuffer_Release(&bk); PyBuffer_Release(&bR);
    PyBuffer_Release(&bt); PyBuffer_Release(&br); PyBuffer_Release(&bi);
    return PyLong_FromLong(done);
}

static int gauss_newton(const double *X, const double *U, Py_ssize_t n, const double *k, double *R, double *t,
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

/* A frame, the lens's two tables and the call's arrays (`count` objects, C-contiguous), acquired
 * together (refine_pass, track_passes): 1, or 0 and an exception with nothing held */
typedef struct {
    Py_buffer gray, ti, to;
    Image im;
    Lens to_ideal, to_image;
    int have_i, have_o;
} FrameLens;

static int get_frame_lens(PyObject *o_gray, PyObject *o_ti, PyObject *o_to, double pad, double step, FrameLens *f,
                          PyObject **objs, Py_buffer *views, const int *writable, int count)
{
    f->have_i = get_lens(o_ti, pad, step, &f->ti, &f->to_ideal);
    if (f->have_i < 0)
        return 0;
    f->have_o = get_lens(o_to, pad, step, &f->to, &f->to_image);
    if (f->have_o < 0) {
        if (f->have_i) PyBuffer_Release(&f->ti);
        return 0;
    }
    if (!get_gray(o_gray, &f->gray, &f->im)) {
        if (f->have_i) PyBuffer_Release(&f->ti);
        if (f->have_o) PyBuffer_Release(&f->to);
        return 0;
    }
    if (!get_all(objs, views, writable, count)) {
        PyBuffer_Release(&f->gray);
        if (f->have_i) PyBuffer_Release(&f->ti);
        if (f->have_o) PyBuffer_Release(&f->to);
        return 0;
    }
    return 1;
}

static void release_frame_lens(FrameLens *f, Py_buffer *views, int count)
{
    release_all(views, count);
    PyBuffer_Release(&f->gray);
    if (f->have_i) PyBuffer_Release(&f->ti);
    if (f->have_o) PyBuffer_Release(&f->to);
}

static int one_pass(const Image *im, const double *quads, Py_ssize_t n, const Profiles *pr, const Lens *to_ideal,
                    const Lens *to_image, const double *fallback, double *pts, unsigned char *good, double *C,
                    double *D, double *W, double *R, double *ideal, double *image)
{
    /* one edge pass from quads (frame pixels): the edges measured (through the lens) and fitted, the
     * corners where they cross (ideal; `fallback` where an edge pair does not), and the corners back
     * through the lens (image); 0 when out of memory */
    if (!measure_faces(im, quads, n, pr, to_ideal, pts, good) || !fit_edges(pts, good, 4 * n, pr->m, C, D, W, R))
        return 0;
    corners_of(C, D, W, n, pr->m, fallback, ideal);
    memcpy(image, ideal, sizeof(double) * (size_t)(8 * n));
    lens_points(to_image, image, 4 * n);
    return 1;
}

/* refine_pass(gray, quads, fallback, along, across, halfwidth_q, max_half, cells, plateau_min_q, min_contrast,
 *             max_offset, to_ideal, to_image, pad, step, pts, good, c, d, w, r, ideal, image, plane):
 * one edge pass of MarkerDetector.track in one call -- measure (through the lens), fit, corners (ideal,
 * `fallback` where an edge pair does not cross), and the corners back through the lens (image) */
static PyObject *refine_pass(PyObject *self, PyObject *args)
{
    PyObject *o_gray, *o_table_i, *o_table_o;
    PyObject *o[13];  /* quads fallback along across | pts good c d w r ideal image */
    double halfwidth_q, max_half, plateau_min_q, min_contrast, max_offset, pad, step;
    int cells;
    int plane;
    if (!PyArg_ParseTuple(args, "OOOOOddidddOOddOOOOOOOOp", &o_gray, &o[0], &o[1], &o[2], &o[3], &halfwidth_q, &max_half,
                          &cells, &plateau_min_q, &min_contrast, &max_offset, &o_table_i, &o_table_o, &pad, &step,
                          &o[4], &o[5], &o[6], &o[7], &o[8], &o[9], &o[10], &o[11], &plane))
        return NULL;
    Py_buffer v[12];
    static const int writable[12] = {0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1};
    FrameLens f;
    if (!get_frame_lens(o_gray, o_table_i, o_table_o, pad, step, &f, o, v, writable, 12))
        return NULL;
    const Image im = f.im;
    const Lens lens_i = f.to_ideal, lens_o = f.to_image;
    Py_ssize_t n = v[0].len / 64, m = v[2].len / 8, p = v[3].len / 8;
    /* sizes: fallback, ideal, image (n, 4, 2); pts (n, 4, m, 2); good (n, 4, m) bytes; c, d (n, 4, 2); w, r (n, 4, m) */
    if (v[1].len != 64 * n || v[4].len != 64 * n * m || v[5].len != 4 * n * m || v[6].len != 64 * n
        || v[7].len != 64 * n || v[8].len != 32 * n * m || v[9].len != 32 * n * m || v[10].len != 64 * n
        || v[11].len != 64 * n || m < 1 || p < 2) {
        release_frame_lens(&f, v, 12);
        PyErr_SetString(PyExc_ValueError, "refine_pass: arrays of mismatched sizes, or fewer than 1 x 2 samples");
        return NULL;
    }
    Profiles pr = {(const double *)v[2].buf, (const double *)v[3].buf, m, p, halfwidth_q, max_half, plateau_min_q,
                   min_contrast, max_offset, cells, plane};
    double *pts = (double *)v[4].buf, *ideal = (double *)v[10].buf, *image = (double *)v[11].buf;
    int fine;
    Py_BEGIN_ALLOW_THREADS
    fine = one_pass(&im, (const double *)v[0].buf, n, &pr, &lens_i, &lens_o, (const double *)v[1].buf, pts,
                    (unsigned char *)v[5].buf, (double *)v[6].buf, (double *)v[7].buf, (double *)v[8].buf,
                    (double *)v[9].buf, ideal, image);
    Py_END_ALLOW_THREADS
    release_frame_lens(&f, v, 12);
    if (!fine)
        return PyErr_NoMemory();
    Py_RETURN_NONE;
}

/* track_passes(gray, quads, c_along, c_across, c_halfwidth_q, c_max_half, f_along, f_across, f_halfwidth_q,
 *              f_max_half, passes, cells, plateau_min_q, min_contrast, max_offset, to_ideal, to_image, pad, step,
 *              corner_gain, sigma_floor, out_image, out_ideal, out_stats):
 * MarkerDetector.track's edge work in one call -- the wide coarse pass from the predicted corners
 * (their fallback: themselves through the lens), `passes` fine ones, each from the last, and per face
 * (out_stats, n x 6): the fewest points an edge kept after the coarse pass and after the last, the
 * largest edge RMS about its line (EdgeFit.edge_rms_px), the corners' largest move over the fine
 * passes, the coarse quad's mean side, and the corner noise (EdgeFit.corner_sigma_px). The same
 * steps as the Python path's refine_pass calls and numpy checks, without their per-call cost. */
static PyObject *track_passes(PyObject *self, PyObject *args)
{
    PyObject *o_gray, *o_table_i, *o_table_o;
    PyObject *o[8];  /* quads c_along c_across f_along f_across | image ideal stats */
    double c_hq, c_max, f_hq, f_max, plateau_min_q, min_contrast, max_offset, pad, step, gain, floor_px;
    int passes, cells;
    if (!PyArg_ParseTuple(args, "OOOOddOOddiidddOOddddOOO", &o_gray, &o[0], &o[1], &o[2], &c_hq, &c_max, &o[3], &o[4],
                          &f_hq, &f_max, &passes, &cells, &plateau_min_q, &min_contrast, &max_offset, &o_table_i,
                          &o_table_o, &pad, &step, &gain, &floor_px, &o[5], &o[6], &o[7]))
        return NULL;
    Py_buffer v[8];
    static const int writable[8] = {0, 0, 0, 0, 0, 1, 1, 1};
    FrameLens f;
    if (!get_frame_lens(o_gray, o_table_i, o_table_o, pad, step, &f, o, v, writable, 8))
        return NULL;
    const Image im = f.im;
    const Lens lens_i = f.to_ideal, lens_o = f.to_image;
    Py_ssize_t n = v[0].len / 64, mc = v[1].len / 8, pc = v[2].len / 8, mf = v[3].len / 8, pf = v[4].len / 8;
    if (v[0].len != 64 * n || v[5].len != 64 * n || v[6].len != 64 * n || v[7].len != 48 * n || mc < 1 || pc < 2
        || mf < 1 || pf < 2 || passes < 1) {
        release_frame_lens(&f, v, 8);
        PyErr_SetString(PyExc_ValueError, "track_passes: arrays of mismatched sizes, fewer than 1 x 2 samples, or no pass");
        return NULL;
    }
    const double *quads = (const double *)v[0].buf;
    double *image = (double *)v[5].buf, *ideal = (double *)v[6].buf, *stats = (double *)v[7].buf;
    Profiles prc = {(const double *)v[1].buf, (const double *)v[2].buf, mc, pc, c_hq, c_max, plateau_min_q,
                    min_contrast, max_offset, cells, 0};
    Profiles prf = {(const double *)v[3].buf, (const double *)v[4].buf, mf, pf, f_hq, f_max, plateau_min_q,
                    min_contrast, max_offset, cells, 0};
    Py_ssize_t mm = mc > mf ? mc : mf;
    int fine = 1;
    Py_BEGIN_ALLOW_THREADS
    /* scratch: edge points, usability, lines, weights, distances; the coarse corners; a second corner set */
    double *pts = (double *)malloc(sizeof(double) * (size_t)(n * 4 * mm * 4 + n * 8 * 5 + 1));
    unsigned char *good = (unsigned char *)malloc((size_t)(n * 4 * mm + 1));
    if (!pts || !good) {
        fine = 0;
    } else {
        double *W = pts + n * 4 * mm * 2, *R = W + n * 4 * mm, *C = R + n * 4 * mm, *D = C + n * 8;
        double *image0 = D + n * 8, *prev_ideal = image0 + n * 8, *fallback = prev_ideal + n * 8;
        memcpy(fallback, quads, sizeof(double) * (size_t)(8 * n));
        lens_points(&lens_i, fallback, 4 * n);
        fine = one_pass(&im, quads, n, &prc, &lens_i, &lens_o, fallback, pts, good, C, D, W, R, ideal, image0);
        if (fine) {
            for (Py_ssize_t i = 0; i < n; i++) {
                double fewest = INFINITY;
                for (int k = 0; k < 4; k++) {
                    double sw = 0.0;
                    for (Py_ssize_t j = 0; j < mc; j++)
                        sw += W[(i * 4 + k) * mc + j];
                    fewest = sw < fewest ? sw : fewest;
                }
                stats[6 * i] = fewest;
            }
            memcpy(image, image0, sizeof(double) * (size_t)(8 * n));
        }
        for (int pass = 0; fine && pass < passes; pass++) {
            memcpy(prev_ideal, ideal, sizeof(double) * (size_t)(8 * n));
            prf.plane = pass == passes - 1;  /* the levels' plane for the pass that measures the corners */
            fine = one_pass(&im, image, n, &prf, &lens_i, &lens_o, prev_ideal, pts, good, C, D, W, R, ideal, image);
        }
        for (Py_ssize_t i = 0; fine && i < n; i++) {
            double fewest = INFINITY, worst_rms = 0.0, kept = 0.0, ssr = 0.0, move = 0.0, side = 0.0;
            for (int k = 0; k < 4; k++) {
                double sw = 0.0, swr = 0.0;
                for (Py_ssize_t j = 0; j < mf; j++) {
                    double w = W[(i * 4 + k) * mf + j], r = R[(i * 4 + k) * mf + j];
                    sw += w;
                    swr += w * r * r;
                }
                fewest = sw < fewest ? sw : fewest;
                double rms = sqrt(swr / (sw > 1.0 ? sw : 1.0));
                worst_rms = rms > worst_rms ? rms : worst_rms;
                kept += sw;
                ssr += swr;
                const double *a = image0 + 8 * i + 2 * k, *b = image0 + 8 * i + 2 * ((k + 1) % 4);
                side += sqrt((b[0] - a[0]) * (b[0] - a[0]) + (b[1] - a[1]) * (b[1] - a[1]));
                double mx = image[8 * i + 2 * k] - a[0], my = image[8 * i + 2 * k + 1] - a[1];
                double d = sqrt(mx * mx + my * my);
                move = d > move ? d : move;
            }
            double dof = kept - 8.0 > 1.0 ? kept - 8.0 : 1.0, per_edge = kept / 4.0 > 2.0 ? kept / 4.0 : 2.0;
            double sigma = sqrt(ssr / dof) * sqrt(gain / per_edge);
            double *st = stats + 6 * i;
            st[1] = fewest;
            st[2] = worst_rms;
            st[3] = move;
            st[4] = 0.25 * side;
            st[5] = sigma > floor_px ? sigma : floor_px;
        }
    }
    free(pts);
    free(good);
    Py_END_ALLOW_THREADS
    release_frame_lens(&f, v, 8);
    if (!fine)
        return PyErr_NoMemory();
    Py_RETURN_NONE;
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

static void ippe_one(const double *uv, const double *k, double size, double *R, double *t, double *err)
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

/* ippe_square(ideal (n,4,2), k (fx, fy, cx, cy), size, R (n,2,3,3) out, t (n,2,3) out, err (n,2) out):
 * both IPPE poses of each quad, best reprojection first (NaN where the square is degenerate) */
static PyObject *ippe_square(PyObject *self, PyObject *args)
{
    PyObject *o_q, *o_k, *o_R, *o_t, *o_e;
    double size;
    if (!PyArg_ParseTuple(args, "OOdOOO", &o_q, &o_k, &size, &o_R, &o_t, &o_e))
        return NULL;
    Py_buffer bq, bk, bR, bt, be;
    if (get(o_q, &bq, PyBUF_C_CONTIGUOUS, 8, -1, "ideal") < 0)
        return NULL;
    Py_ssize_t n = bq.len / 64;
    int bad = bq.len != 64 * n;
    if (bad)
        PyErr_SetString(PyExc_ValueError, "ideal: not (n, 4, 2)");
    if (!bad && get(o_k, &bk, PyBUF_C_CONTIGUOUS, 8, 4, "k") < 0) bad = 1;
    else if (!bad && get(o_R, &bR, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE, 8, 18 * n, "R") < 0) { PyBuffer_Release(&bk); bad = 1; }
    else if (!bad && get(o_t, &bt, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE, 8, 6 * n, "t") < 0) {
        PyBuffer_Release(&bk); PyBuffer_Release(&bR); bad = 1;
    } else if (!bad && get(o_e, &be, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE, 8, 2 * n, "err") < 0) {
        PyBuffer_Release(&bk); PyBuffer_Release(&bR); PyBuffer_Release(&bt); bad = 1;
    }
    if (bad) {
        PyBuffer_Release(&bq);
        return NULL;
    }
    const double *q = (const double *)bq.buf, *k = (const double *)bk.buf;
    double *R = (double *)bR.buf, *t = (double *)bt.buf, *e = (double *)be.buf;
    for (Py_ssize_t i = 0; i < n; i++)
        ippe_one(q + 8 * i, k, size, R + 18 * i, t + 6 * i, e + 2 * i);
    PyBuffer_Release(&bq); PyBuffer_Release(&bk); PyBuffer_Release(&bR); PyBuffer_Release(&bt); PyBuffer_Release(&be);
    Py_RETURN_NONE;
}

/* sigmas68(info, sigma2, t, ref_R, ref_t, ref_cov, z68, out): uncertainty.object_sigmas_mm for m
 * objects in one call: each fit's translation covariance sigma² (JᵀJ)⁻¹[3:, 3:], carried into the
 * reference frame with the reference's own covariance (uncertainty._in_reference), and the radius
 * holding 68 % of it (uncertainty.radii68; z68 its normal quantile). False when an information
 * matrix is singular (the caller's numpy path then takes the pseudo-inverse). */
static PyObject *sigmas68(PyObject *self, PyObject *args)
{
    PyObject *o[7];
    double z68;
    if (!PyArg_ParseTuple(args, "OOOOOOdO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &z68, &o[6]))
        return NULL;
    Py_buffer v[7];
    int writable[7] = {0, 0, 0, 0, 0, 0, 1};
    if (!get_all(o, v, writable, 7))
        return NULL;
    Py_ssize_t m = v[6].len / 8;
    const Py_ssize_t bytes[7] = {288 * m, 8 * m, 24 * m, 72, 24, 288, 8 * m};
    if (!sized(v, bytes, 7, "sigmas68: info (m, 6, 6), sigma2 (m,), t (m, 3), ref R, t, cov, out (m,)"))
        return NULL;
    const double *info = (const double *)v[0].buf, *s2 = (const double *)v[1].buf, *t = (const double *)v[2].buf;
    const double *R = (const double *)v[3].buf, *rt = (const double *)v[4].buf, *rc = (const double *)v[5].buf;
    double *out = (double *)v[6].buf;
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
    release_all(v, 7);
    return PyBool_FromLong(ok);
}

/* facing(centres, normals, corners, R, t, cos_min, k, to_image, pad, step, out_uv, out_facing):
 * search.facing_faces for one object at pose (R, t): which of its n faces turn toward the camera
 * (the cosine between the outward normal and the line of sight above cos_min, the centre in
 * front) and their corners in the image (pinhole, then the lens's to_image table: the detector's
 * own distortion, < 0.002 px from cv2.projectPoints inside the frame). Returns how many face. */
static PyObject *facing(PyObject *self, PyObject *args)
{
    PyObject *o[9], *o_table;
    double cos_min, pad, step;
    if (!PyArg_ParseTuple(args, "OOOOOdOOddOO", &o[0], &o[1], &o[2], &o[3], &o[4], &cos_min, &o[5], &o_table,
                          &pad, &step, &o[6], &o[7]))
        return NULL;
    Py_buffer v[8], vt;
    int writable[8] = {0, 0, 0, 0, 0, 0, 1, 1};
    if (!get_all(o, v, writable, 8))
        return NULL;
    Py_ssize_t n = v[7].len;
    const Py_ssize_t bytes[8] = {24 * n, 24 * n, 96 * n, 72, 24, 32, 64 * n, n};
    Lens lens;
    int has = 0;
    if (!sized(v, bytes, 8, "facing: centres, normals (n, 3), corners (n, 4, 3), R, t, k, out_uv (n, 4, 2), "
                            "out_facing (n,) uint8"))
        return NULL;
    if ((has = get_lens(o_table, pad, step, &vt, &lens)) < 0) {
        release_all(v, 8);
        return NULL;
    }
    const double *C = (const double *)v[0].buf, *N = (const double *)v[1].buf, *X = (const double *)v[2].buf;
    const double *R = (const double *)v[3].buf, *t = (const double *)v[4].buf, *k = (const double *)v[5].buf;
    double *uv = (double *)v[6].buf;
    unsigned char *out = (unsigned char *)v[7].buf;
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
    if (has)
        PyBuffer_Release(&vt);
    release_all(v, 8);
    return PyLong_FromLong(count);
}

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
static PyObject *smooth_step(PyObject *self, PyObject *args)
{
    PyObject *o[9];
    double dt;
    if (!PyArg_ParseTuple(args, "OdOOOOOOOO", &o[0], &dt, &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8]))
        return NULL;
    Py_buffer v[9];
    int writable[9] = {0, 0, 0, 0, 0, 1, 1, 1, 1};
    if (!get_all(o, v, writable, 9))
        return NULL;
    const Py_ssize_t bytes[9] = {144, 72, 24, 288, 24, 152, 144, 288, 288};
    if (!sized(v, bytes, 9, "smooth_step: motion (18,), R, t, cov (6, 6), gains (3,), innovations (19,), "
                            "out_motion (18,), filtered, reported (6, 6)"))
        return NULL;
    const double *m = (const double *)v[0].buf, *PR = (const double *)v[1].buf, *pt = (const double *)v[2].buf;
    const double *cov = (const double *)v[3].buf, *gains = (const double *)v[4].buf;
    double *inn = (double *)v[5].buf, *om = (double *)v[6].buf, *filt = (double *)v[7].buf, *rep = (double *)v[8].buf;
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
    release_all(v, 9);
    Py_RETURN_NONE;
}

static int carried_ippe(const double *uv, const double *k, double size, const double *FR, const double *fc,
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

static double rms_of(const double *res, Py_ssize_t n)
{
    /* the RMS of n distances, summed in order */
    double ss = 0.0;
    for (Py_ssize_t i = 0; i < n; i++)
        ss += res[i] * res[i];
    return sqrt(ss / (double)n);
}

static double view_deg(const double *R, const double *t, const double *normal, const double *centre)
{
    /* pose.view_angle_deg: a face's outward normal against its line of sight */
    double nrm[3], ctr[3];
    rigid(R, NULL, normal, nrm);
    rigid(R, t, centre, ctr);
    double c = -(nrm[0] * ctr[0] + nrm[1] * ctr[1] + nrm[2] * ctr[2]) / sqrt(ctr[0] * ctr[0] + ctr[1] * ctr[1] + ctr[2] * ctr[2]);
    return acos(c < -1.0 ? -1.0 : (c > 1.0 ? 1.0 : c)) * (180.0 / M_PI);
}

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

/* flat_fits(ideal (4,2), k, size, face_R (3,3), face_c (3,), obj (4,3), max_view_cos, iterations, R (2,3,3),
 *           t (2,3), res (2,4), info (2,6,6), ok (2,) uint8): the reference's two candidates from one flat
 * face (ReferenceTracker._candidates and _fit): both IPPE poses carried to the object frame, each that
 * faces the camera within the view limit refined `iterations` Gauss-Newton steps over the face's
 * corners; ok[i] when pose i faces the camera. Returns 2, or 0 when IPPE did not give two finite poses
 * (the caller's cv2 path). */
static PyObject *flat_fits(PyObject *self, PyObject *args)
{
    PyObject *o[11];
    double size, max_view_cos;
    int iterations;
    if (!PyArg_ParseTuple(args, "OOdOOOdiOOOOO", &o[0], &o[1], &size, &o[2], &o[3], &o[4], &max_view_cos, &iterations,
                          &o[5], &o[6], &o[7], &o[8], &o[9]))
        return NULL;
    Py_buffer v[10];
    int writable[10] = {0, 0, 0, 0, 0, 1, 1, 1, 1, 1};
    if (!get_all(o, v, writable, 10))
        return NULL;
    const Py_ssize_t bytes[10] = {64, 32, 72, 24, 96, 144, 48, 64, 576, 2};
    if (!sized(v, bytes, 10, "flat_fits: ideal (4, 2), k, face R, centre, obj (4, 3), R (2, 3, 3), t (2, 3), "
                             "res (2, 4), info (2, 6, 6), ok (2,) uint8"))
        return NULL;
    const double *uv = (const double *)v[0].buf, *k = (const double *)v[1].buf, *FR = (const double *)v[2].buf;
    const double *fc = (const double *)v[3].buf, *X = (const double *)v[4].buf;
    double *R = (double *)v[5].buf, *t = (double *)v[6].buf, *res = (double *)v[7].buf, *info = (double *)v[8].buf;
    unsigned char *ok = (unsigned char *)v[9].buf;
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
    release_all(v, 10);
    return PyLong_FromLong(finite);
}

/* one_face(ideal (4, 2), k, size, face R, centre, normal, obj (4, 3), prior R, prior t, ratio, iterations,
 *          R (3, 3) out, t (3,) out, info (6, 6) out, out (2,) out): PoseSolver._bracelet's path for one
 * face of a tracked bracelet in one call -- both IPPE poses of the face carried to the bracelet (scored
 * by their per-corner RMS, IPPE's own error x sqrt 2), the prior scored by its RMS over the same corners,
 * the candidates within `ratio` of the best (no lower than 0.05 px) and of them the one turned least from
 * the prior, a short Gauss-Newton from it, and `out` the fit's RMS and the face's view angle (deg).
 * Returns 1, or 0 where IPPE gave no two finite poses or a score is NaN (the caller's Python path:
 * its cv2 fallbacks and its sort are the reference there). */
static PyObject *one_face(PyObject *self, PyObject *args)
{
    PyObject *o[12];
    double size, ratio;
    int iterations;
    if (!PyArg_ParseTuple(args, "OOdOOOOOOdiOOOO", &o[0], &o[1], &size, &o[2], &o[3], &o[4], &o[5], &o[6], &o[7],
                          &ratio, &iterations, &o[8], &o[9], &o[10], &o[11]))
        return NULL;
    Py_buffer v[12];
    int writable[12] = {0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1};
    if (!get_all(o, v, writable, 12))
        return NULL;
    const Py_ssize_t bytes[12] = {64, 32, 72, 24, 24, 96, 72, 24, 72, 24, 288, 16};
    if (!sized(v, bytes, 12, "one_face: ideal (4, 2), k, face R, centre, normal, obj (4, 3), prior R, prior t, "
                             "R (3, 3), t (3,), info (6, 6), out (2,)"))
        return NULL;
    const double *uv = (const double *)v[0].buf, *k = (const double *)v[1].buf, *FR = (const double *)v[2].buf;
    const double *fc = (const double *)v[3].buf, *fn = (const double *)v[4].buf, *X = (const double *)v[5].buf;
    const double *pR = (const double *)v[6].buf, *pt = (const double *)v[7].buf;
    double *R = (double *)v[8].buf, *t = (double *)v[9].buf, *info = (double *)v[10].buf, *out = (double *)v[11].buf;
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
            for (int a = 0; a < 3; a++) {
                int i = order[a];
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
    release_all(v, 12);
    return PyLong_FromLong(solved);
}

#define SEARCH_MAX_FACES 16

/* bracelet_search(ideal (n, 4, 2), k, sizes (n,), face Rs (n, 3, 3), centres (n, 3), normals (n, 3),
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
 * IPPE gave no two finite poses, a score is NaN or there are more than SEARCH_MAX_FACES faces (the
 * caller's Python path: its cv2 fallbacks and its sort are the reference there). */
static PyObject *bracelet_search(PyObject *self, PyObject *args)
{
    PyObject *o[13];
    int near_iterations, iterations;
    double outlier_px;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOiidOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8],
                          &near_iterations, &iterations, &outlier_px, &o[9], &o[10], &o[11], &o[12]))
        return NULL;
    int prior = o[7] != Py_None && o[8] != Py_None;
    PyObject *objs[13];  /* the arguments given (the prior's two left out when None), their slots in v */
    int writable[13], count = 0, slot[13];
    for (int i = 0; i < 13; i++) {
        slot[i] = -1;
        if ((i == 7 || i == 8) && !prior)
            continue;
        slot[i] = count;
        writable[count] = i >= 9;
        objs[count++] = o[i];
    }
    Py_buffer v[13];
    if (!get_all(objs, v, writable, count))
        return NULL;
    Py_ssize_t n = v[slot[0]].len / 64;
    const Py_ssize_t bytes[13] = {64 * n, 32, 8 * n, 72 * n, 24 * n, 24 * n, 96 * n, 72, 24, 72, 24, 288, 24};
    Py_ssize_t want[13];
    for (int i = 0; i < 13; i++)
        if (slot[i] >= 0)
            want[slot[i]] = bytes[i];
    if (!sized(v, want, count, "bracelet_search: ideal (n, 4, 2), k, sizes (n,), face Rs (n, 3, 3), centres (n, 3), "
                               "normals (n, 3), obj (4n, 3), prior R, prior t, R (3, 3), t (3,), info (6, 6), out (3,)"))
        return NULL;
    const double *uv = (const double *)v[slot[0]].buf, *k = (const double *)v[slot[1]].buf;
    const double *sizes = (const double *)v[slot[2]].buf, *FR = (const double *)v[slot[3]].buf;
    const double *fc = (const double *)v[slot[4]].buf, *fn = (const double *)v[slot[5]].buf;
    const double *X = (const double *)v[slot[6]].buf;
    const double *pR = prior ? (const double *)v[slot[7]].buf : NULL, *pt = prior ? (const double *)v[slot[8]].buf : NULL;
    double *R = (double *)v[slot[9]].buf, *t = (double *)v[slot[10]].buf, *info = (double *)v[slot[11]].buf;
    double *out = (double *)v[slot[12]].buf;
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
    release_all(v, count);
    return PyLong_FromLong(solved);
}

/* deskew(now (n,4,2), rows (n,4), ideal1 (m1,4,2), rows1 (m1,4), k1 (n,) int64, dt1, ideal2 (m2,4,2),
 *        rows2 (m2,4), k2 (n,) int64, dt2, mid, row_time, out (n,4,2), velocity (n,2), gain (n,)):
 * RollingShutter.correct's corners. Face i was seen in the frame dt1 s before (as its row k1[i]
 * there; -1: not) and dt2 s before (k2[i]); each corner's path through its sightings (the parabola
 * through three, the line through two), each at its own row's time, taken at the middle row's
 * instant; `velocity` the face's corners' mean over the last two sightings (px/s); `gain` what that
 * does to independent corner noise, sqrt of the mean over its corners of the weights' squares (an
 * extrapolation above the middle row amplifies it, an interpolation below averages it). A face not
 * seen before is copied, with a velocity of 0 and a gain of 1. */
static PyObject *deskew(PyObject *self, PyObject *args)
{
    PyObject *o[11];
    double dt1, dt2, mid, row_time;
    if (!PyArg_ParseTuple(args, "OOOOOdOOOdddOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &dt1, &o[5], &o[6], &o[7],
                          &dt2, &mid, &row_time, &o[8], &o[9], &o[10]))
        return NULL;
    Py_buffer v[11];
    int writable[11] = {0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1};
    if (!get_all(o, v, writable, 11))
        return NULL;
    Py_ssize_t n = v[1].len / 32, m1 = v[3].len / 32, m2 = v[6].len / 32;
    const Py_ssize_t bytes[11] = {64 * n, 32 * n, 64 * m1, 32 * m1, 8 * n, 64 * m2, 32 * m2, 8 * n, 64 * n, 16 * n, 8 * n};
    if (!sized(v, bytes, 11, "deskew: now (n, 4, 2), rows (n, 4), ideal1, rows1, k1 (n,) int64, ideal2, rows2, "
               "k2 (n,) int64, out (n, 4, 2), velocity (n, 2), gain (n,)"))
        return NULL;
    const double *P0 = (const double *)v[0].buf, *R0 = (const double *)v[1].buf;
    const double *P1 = (const double *)v[2].buf, *R1 = (const double *)v[3].buf;
    const double *P2 = (const double *)v[5].buf, *R2 = (const double *)v[6].buf;
    const long long *K1 = (const long long *)v[4].buf, *K2 = (const long long *)v[7].buf;
    double *out = (double *)v[8].buf, *vel = (double *)v[9].buf, *gain = (double *)v[10].buf;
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
    release_all(v, 11);
    Py_RETURN_NONE;
}

static int in_and_out(PyObject *args, Py_buffer *v)
{
    /* the (input, output) buffer pair of the one-array kernels: C-contiguous, the second writable */
    PyObject *o[2];
    static const int writable[2] = {0, 1};
    return PyArg_ParseTuple(args, "OO", &o[0], &o[1]) && get_all(o, v, writable, 2);
}

/* inverse6(a, out): out <- a⁻¹ for one 6x6 matrix (a fit's JᵀJ), by solve6 against each unit vector;
 * False when a is singular or nearly so, its product with the answer 1e-6 off the identity (the
 * caller's pseudo-inverse answers).
 * np.linalg.inv's wrapper costs ~15-40 us a call on this 6x6, the arithmetic ~1 us. */
static PyObject *inverse6(PyObject *self, PyObject *args)
{
    Py_buffer v[2];
    if (!in_and_out(args, v))
        return NULL;
    const Py_ssize_t bytes[2] = {288, 288};
    if (!sized(v, bytes, 2, "inverse6: a (6, 6), out (6, 6)"))
        return NULL;
    const double *a = (const double *)v[0].buf;
    double *out = (double *)v[1].buf;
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
    release_all(v, 2);
    return PyBool_FromLong(ok);
}

/* rotations(ra, rb, w, out_w, out_r): a track's turn (vision/motion.py) -- out_w <- the rotation vector of
 * raᵀ rb (the turn from one sighting to the next, body frame) and out_r <- ra exp([w]x) (the last
 * orientation turned on by w); either pair may be None. In Python floats and numpy ~10 us a call. */
static PyObject *rotations(PyObject *self, PyObject *args)
{
    PyObject *o[5];
    if (!PyArg_ParseTuple(args, "OOOOO", &o[0], &o[1], &o[2], &o[3], &o[4]))
        return NULL;
    Py_buffer v[5];
    int have[5], writable[5] = {0, 0, 0, 1, 1};
    const Py_ssize_t bytes[5] = {72, 72, 24, 24, 72};
    for (int i = 0; i < 5; i++) {
        have[i] = o[i] != Py_None;
        if (!have[i])
            continue;
        int got = PyObject_GetBuffer(o[i], &v[i], PyBUF_C_CONTIGUOUS | (writable[i] ? PyBUF_WRITABLE : 0)) == 0;
        if (!got || v[i].len != bytes[i]) {
            if (got) {
                PyBuffer_Release(&v[i]);
                PyErr_SetString(PyExc_ValueError, "rotations: ra, rb (3, 3), w (3,), out_w (3,), out_r (3, 3) float64");
            }
            for (int k = 0; k < i; k++)
                if (have[k]) PyBuffer_Release(&v[k]);
            return NULL;
        }
    }
    const double *ra = have[0] ? (const double *)v[0].buf : NULL;
    if (ra && have[1] && have[3]) {
        double rt[9], m[9];
        transpose(ra, rt, 3, 3);
        matmul(rt, (const double *)v[1].buf, m, 3, 3, 3);
        rotation_log(m, (double *)v[3].buf);
    }
    if (ra && have[2] && have[4]) {
        double e[9];
        rodrigues((const double *)v[2].buf, e);
        matmul(ra, e, (double *)v[4].buf, 3, 3, 3);
    }
    for (int i = 0; i < 5; i++)
        if (have[i]) PyBuffer_Release(&v[i]);
    Py_RETURN_NONE;
}

/* sides(quads, out): each quad's (n, 4, 2) side lengths (n, 4), side k from corner k to corner k + 1
 * (detect.foreshortening and the trackers' face-size checks: ~8 array calls a use in numpy) */
static PyObject *sides(PyObject *self, PyObject *args)
{
    Py_buffer v[2];
    if (!in_and_out(args, v))
        return NULL;
    Py_ssize_t n = v[1].len / 32;
    const Py_ssize_t bytes[2] = {64 * n, 32 * n};
    if (!sized(v, bytes, 2, "sides: quads (n, 4, 2), out (n, 4)"))
        return NULL;
    const double *q = (const double *)v[0].buf;
    double *out = (double *)v[1].buf;
    for (Py_ssize_t i = 0; i < n; i++)
        for (int k = 0; k < 4; k++) {
            const double *a = q + 8 * i + 2 * k, *b = q + 8 * i + 2 * ((k + 1) % 4);
            double dx = b[0] - a[0], dy = b[1] - a[1];
            out[4 * i + k] = sqrt(dx * dx + dy * dy);
        }
    release_all(v, 2);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"refine_pass", refine_pass, METH_VARARGS, "One edge pass of MarkerDetector.track (see vision/edges.py)."},
    {"track_passes", track_passes, METH_VARARGS, "MarkerDetector.track's edge passes and checks (see vision/detect.py)."},
    {"refine", refine, METH_VARARGS, "Gauss-Newton pose refinement (see vision/pose.py)."},
    {"ippe_square", ippe_square, METH_VARARGS, "Both IPPE poses of square faces (see vision/pose.py)."},
    {"lookup", lookup, METH_VARARGS, "Points moved in place by a LensMap table (see vision/edges.py)."},
    {"corners", corners, METH_VARARGS, "EdgeFit.corners (see vision/edges.py)."},
    {"code", code, METH_VARARGS, "MarkerDetector.code_matches for known ids (see vision/detect.py)."},
    {"measure", measure, METH_VARARGS, "Edge points and their usability along quads' edges (see vision/edges.py)."},
    {"fit", fit, METH_VARARGS, "Lines through edge points with one round of outlier rejection (see vision/edges.py)."},
    {"facing", facing, METH_VARARGS, "The faces of an object turned toward the camera and their image corners (see vision/search.py)."},
    {"smooth_step", smooth_step, METH_VARARGS, "The reference filter's step (see vision/reference.py)."},
    {"bracelet_search", bracelet_search, METH_VARARGS, "A bracelet's pose from its faces' IPPE candidates (see vision/pose.py)."},
    {"one_face", one_face, METH_VARARGS, "A tracked bracelet's pose from one face (see vision/pose.py)."},
    {"flat_fits", flat_fits, METH_VARARGS, "The reference's two candidate fits from one flat face (see vision/reference.py)."},
    {"deskew", deskew, METH_VARARGS, "Corners carried to the middle row's instant (see vision/shutter.py)."},
    {"inverse6", inverse6, METH_VARARGS, "The inverse of one 6x6 matrix (see vision/uncertainty.py)."},
    {"rotations", rotations, METH_VARARGS, "A track's turn between sightings and its predicted orientation (see vision/motion.py)."},
    {"sides", sides, METH_VARARGS, "Quads' side lengths (see vision/detect.py)."},
    {"sigmas68", sigmas68, METH_VARARGS, "object_sigmas_mm's covariance algebra and 68 % radius (see vision/uncertainty.py)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels", "The per-frame arithmetic of vision/edges.py and vision/pose.py, compiled.",
                                    -1, methods};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
