/* The compiled kernel's shared header: the argument specs every entry point is checked against,
 * the frame and lens types, and the small pieces of arithmetic more than one domain uses.
 *
 * The files, one domain each (built as one extension, movitd.vision._kernels, by setup.py):
 *   args.c            the argument specs' acquisition and checks, the InputError exception
 *   edges.c           sampling and edges: the lens tables, edge profiles, line fits, corners, passes
 *   code_check.c      the code cells under a quad against a marker's
 *   ippe_refine.c     IPPE for a square, the Gauss-Newton pose refinement, the reference's fits
 *   bracelet_search.c a bracelet's pose from its faces, the faces that turn toward the camera
 *   deskew_filters.c  the rolling shutter's deskew, the reference filter, the motion and noise algebra
 *   module.c          the method table
 *
 * Every entry point acquires its array arguments through one table (an Arg per array: element type,
 * dimensions and shape, output or not) and one call, acquire(), that checks what the arithmetic
 * assumes (C order, alignment, an output overlapping no other argument) and holds every buffer
 * until release(). A violation raises InputError (a ValueError) naming the function and the
 * argument, with nothing held; the Python callers treat it as a frame they cannot use.
 */
#ifndef MOVITD_KERNELS_H
#define MOVITD_KERNELS_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* -- argument specs (args.c) -- */

#define MAX_ARGS 16
#define MAX_NDIM 4
#define MAX_VARS 8
#define ANY (-1)             /* a dimension of any size */
#define VAR(i) (-2 - (i))    /* a size named by the spec (n, m, ...), the same wherever it appears */

enum { F64 = 'd', F32 = 'f', U8 = 'B', I64 = 'q', GRAY = 'g' };
enum { IN = 0, OUT = 1, OPTIONAL = 2, FLAT = 4 };  /* FLAT: any shape of the spec's element count (args.c) */

typedef struct {
    const char *name;
    char type;       /* F64, F32, U8 (uint8 or bool), I64, GRAY (a 2-d uint8 frame, rows contiguous, not empty) */
    signed char ndim;
    unsigned char flags;
    Py_ssize_t shape[MAX_NDIM];
} Arg;

typedef struct {
    const char *func;
    const char *vars;  /* the names of VAR(0), VAR(1), ... for messages, e.g. "nm" */
    int count;
    Arg args[MAX_ARGS];
} Spec;

typedef struct {
    const Spec *spec;
    Py_buffer view[MAX_ARGS];
    char held[MAX_ARGS];
    Py_ssize_t var[MAX_VARS];
} Args;

extern PyObject *InputError;

int acquire(const Spec *spec, PyObject *const *objs, Args *a);  /* 1, or 0 with InputError and nothing held */
void release(Args *a);
int input_error(const Args *a, const char *arg, const char *fmt, ...);  /* releases a, raises; returns 0 */
int finite_all(const double *x, Py_ssize_t count);
int finite_arg(Args *a, int i);  /* argument i has no NaN or infinity, else released and InputError */
int check_finite(Args *a, const char *name, double value);
int check_range(Args *a, const char *name, double value, double lo, double hi);
int check_count(Args *a, const char *name, long value, long lo, long hi);

static inline const double *cdbl(const Args *a, int i) { return a->held[i] ? (const double *)a->view[i].buf : NULL; }
static inline double *dbl(const Args *a, int i) { return (double *)a->view[i].buf; }
static inline unsigned char *u8(const Args *a, int i) { return (unsigned char *)a->view[i].buf; }

/* -- frames and lenses -- */

typedef struct {
    const unsigned char *img;
    Py_ssize_t w, h, stride;
} Image;

typedef struct {
    const float *table;  /* (rows, cols, 2) displacement, NULL: no lens */
    Py_ssize_t rows, cols;
    double pad, step;
    double inv_step;  /* 1 / step when that is exact (a power of two, LensMap's 2), else 0 */
} Lens;

static inline Image image_of(const Args *a, int i)
{
    const Py_buffer *v = &a->view[i];
    Image im = {(const unsigned char *)v->buf, v->shape[1], v->shape[0], v->strides[0]};
    return im;
}

/* a lens (table or None, pad, step) whose table is argument i of `a` (checked: finite pad, step > 0) */
int lens_of(Args *a, int i, double pad, double step, Lens *lens);

static inline void lens_apply(const Lens *lens, double *x, double *y)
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

static inline void lens_points(const Lens *lens, double *pts, Py_ssize_t count)
{
    /* `count` points (x, y) moved in place by the lens table (none: left as they are) */
    if (lens->table)
        for (Py_ssize_t i = 0; i < count; i++)
            lens_apply(lens, pts + 2 * i, pts + 2 * i + 1);
}

static inline double sample(const unsigned char *img, Py_ssize_t stride, Py_ssize_t w, Py_ssize_t h, double x, double y)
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

/* -- small linear algebra, row-major -- */

static inline void matmul(const double *A, const double *B, double *C, int n, int m, int p)
{
    /* C (n x p) = A (n x m) B (m x p) */
    for (int r = 0; r < n; r++)
        for (int c = 0; c < p; c++) {
            double acc = 0.0;
            for (int l = 0; l < m; l++)
                acc += A[m * r + l] * B[p * l + c];
            C[p * r + c] = acc;
        }
}

static inline void transpose(const double *A, double *T, int n, int m)
{
    /* T (m x n) = Aᵀ, A (n x m) */
    for (int r = 0; r < n; r++)
        for (int c = 0; c < m; c++)
            T[n * c + r] = A[m * r + c];
}

static inline void rigid(const double *R, const double *t, const double *x, double *out)
{
    /* out = R x + t (t NULL: R x alone) */
    for (int r = 0; r < 3; r++)
        out[r] = R[3 * r] * x[0] + R[3 * r + 1] * x[1] + R[3 * r + 2] * x[2] + (t ? t[r] : 0.0);
}

void rodrigues(const double *w, double *R);          /* exp([w]x) */
int solve6(double *A, double *b);                    /* A x = b in place (b <- x); 0 when singular */

/* -- pose arithmetic shared by ippe_refine.c and bracelet_search.c -- */

#define MAX_ITERATIONS 100  /* Gauss-Newton steps a call may ask for (the callers ask 1-20) */

double cost_and_normal(const double *X, const double *U, Py_ssize_t n, const double *k, const double *R,
                       const double *t, double *H, double *g, double *res);
int gauss_newton(const double *X, const double *U, Py_ssize_t n, const double *k, double *R, double *t,
                 int iterations, double *res, double *info);
void ippe_one(const double *uv, const double *k, double size, double *R, double *t, double *err);
int carried_ippe(const double *uv, const double *k, double size, const double *FR, const double *fc,
                 double *R, double *t, double *err, double *Rm, double *tm);
double rms_of(const double *res, Py_ssize_t n);
double view_deg(const double *R, const double *t, const double *normal, const double *centre);
int check_intrinsics(Args *a, int i);  /* k (fx, fy, cx, cy): finite, fx and fy not 0 */

/* -- the entry points (module.c's table) -- */

PyObject *lookup(PyObject *self, PyObject *args);
PyObject *measure(PyObject *self, PyObject *args);
PyObject *fit(PyObject *self, PyObject *args);
PyObject *corners(PyObject *self, PyObject *args);
PyObject *refine_pass(PyObject *self, PyObject *args);
PyObject *track_passes(PyObject *self, PyObject *args);
PyObject *sides(PyObject *self, PyObject *args);
PyObject *code(PyObject *self, PyObject *args);
PyObject *refine(PyObject *self, PyObject *args);
PyObject *ippe_square(PyObject *self, PyObject *args);
PyObject *flat_fits(PyObject *self, PyObject *args);
PyObject *one_face(PyObject *self, PyObject *args);
PyObject *bracelet_search(PyObject *self, PyObject *args);
PyObject *facing(PyObject *self, PyObject *args);
PyObject *deskew(PyObject *self, PyObject *args);
PyObject *smooth_step(PyObject *self, PyObject *args);
PyObject *sigmas68(PyObject *self, PyObject *args);
PyObject *inverse6(PyObject *self, PyObject *args);
PyObject *rotations(PyObject *self, PyObject *args);

#endif
