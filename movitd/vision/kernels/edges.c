/* Sampling and edges: the lens tables, the edge profiles across a quad's sides (EdgeProfiles.measure),
 * the lines through their edge points (EdgeFit), the corners where they cross, and the passes of
 * MarkerDetector.track that chain them (vision/edges.py, vision/detect.py).
 *
 * Every face of every frame goes through EdgeProfiles.measure and EdgeFit three times. In numpy
 * that is ~60 array calls a pass, and on a Cortex-A53 the calls, not the arithmetic, are the cost
 * (1.3 ms a frame for seven faces on one x86 core). These functions do the very same arithmetic
 * in one call each; edges.py falls back to its numpy code when the kernel was not built, and
 * tests/test_edges.py and tests/test_kernel_agreement.py hold the two to each other.
 *
 * What the fast paths assume is checked at the door: a non-empty frame, `across` finite and evenly
 * spaced from low to high (the samples are stepped in fixed point, and the trapezoid's spacing is
 * its first), a bounded half-width. A quad's own corners may be anything: a NaN or a corner far
 * outside the frame reads as no edge there.
 */
#include "kernels.h"

#define MAX_SAMPLES 1024  /* profiles along an edge, samples across one */
#define MAX_HALF_PX 1e6
#define MAX_PASSES 16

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


typedef struct {
    const double *along, *across;
    Py_ssize_t m, p;
    double halfwidth_q, max_half, plateau_min_q, min_contrast, max_offset;
    int cells;
    int plane;  /* big markers' levels: 1 a plane over the marker (plane_levels), 0 one median level */
} Profiles;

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
    Py_ssize_t kq = p / 6 > 2 ? p / 6 : 2;  /* profiles_of ensures p >= 2 and m >= 1 */
    /* s rises evenly (profiles_of), so its ends bound the profile and the samples can be stepped */
    double ds = s[1] - s[0], smin = s[0], smax = s[p - 1];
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
                int inside = x0 >= 0.0 && x1 >= 0.0 && y0 >= 0.0 && y1 >= 0.0 && x0 < w - 1 && x1 < w - 1
                             && y0 < h - 1 && y1 < h - 1;
                long long X0 = 0, Y0 = 0, dX = 0, dY = 0;
                if (inside) {
                    /* evenly spaced samples (linspace, as every caller's): stepped in fixed point,
                     * a 65536th of a pixel off at most per step, where a multiply and a conversion
                     * per coordinate and sample were a fifth of the pass */
                    double sx = nx[k] * half[k] * 65536.0, sy = ny[k] * half[k] * 65536.0;
                    double bx = fx * 65536.0, by = fy * 65536.0;
                    X0 = (long long)(bx + sx * s[0]);
                    Y0 = (long long)(by + sy * s[0]);
                    dX = (long long)(sx * ds);
                    dY = (long long)(sy * ds);
                    /* the stepped ends themselves inside, with their right and lower taps: the steps'
                     * rounding may carry the last a hair past where the double test put it */
                    long long X1 = X0 + (p - 1) * dX, Y1 = Y0 + (p - 1) * dY;
                    inside = (X0 | Y0 | X1 | Y1) >= 0 && (X0 >> 16) < w - 1 && (X1 >> 16) < w - 1
                             && (Y0 >> 16) < h - 1 && (Y1 >> 16) < h - 1;
                }
                if (inside) {
                    /* the whole profile inside the frame: no clamping (sample_fixed) */
                    for (Py_ssize_t a = 0; a < p; a++)
                        v[a] = sample_fixed(img, stride, X0 + a * dX, Y0 + a * dY);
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


/* -- the entry points -- */

static int profiles_of(Args *a, int along, int across, int cells, double halfwidth_q, double max_half,
                       const double *levels, int plane, Profiles *pr)
{
    /* an EdgeProfiles pattern (arguments along, across of `a`) with its widths and levels, checked for
     * what measure_faces assumes: finite samples, `across` rising evenly (to a billionth of its
     * spacing, as linspace gives), a half-width that keeps every sample's fixed-point place in range */
    const double *t = cdbl(a, along), *s = cdbl(a, across);
    Py_ssize_t m = a->view[along].len / 8, p = a->view[across].len / 8;
    const char *na = a->spec->args[along].name, *ns = a->spec->args[across].name;
    if (m < 1 || m > MAX_SAMPLES)
        return input_error(a, na, "%zd profiles along an edge, not 1 to %d", m, MAX_SAMPLES);
    if (p < 2 || p > MAX_SAMPLES)
        return input_error(a, ns, "%zd samples across an edge, not 2 to %d", p, MAX_SAMPLES);
    if (!finite_arg(a, along) || !finite_arg(a, across))
        return 0;
    double ds = s[1] - s[0];
    if (!(ds > 0.0) || fabs(s[0]) > 1e3 || fabs(s[p - 1]) > 1e3)
        return input_error(a, ns, "not rising within [-1000, 1000]");
    for (Py_ssize_t i = 2; i < p; i++)
        if (fabs(s[i] - (s[0] + (double)i * ds)) > 1e-9 * ds)
            return input_error(a, ns, "not evenly spaced (sample %zd)", i);
    if (!check_count(a, "cells", cells, 1, 64) || !check_range(a, "halfwidth_q", halfwidth_q, 0.0, 1e3)
        || !check_range(a, "max_half_px", max_half, 1e-3, MAX_HALF_PX) || !check_finite(a, "plateau_min_q", levels[0])
        || !check_finite(a, "min_contrast", levels[1]) || !check_finite(a, "max_offset", levels[2]))
        return 0;
    Profiles p_ = {t, s, m, p, halfwidth_q, max_half, levels[0], levels[1], levels[2], cells, plane};
    *pr = p_;
    return 1;
}

/* lookup(table, pad, step, pts): pts (..., 2) float64 moved in place by LensMap's table */
static const Spec LOOKUP = {"lookup", "n", 2, {
    {"table", F32, 3, IN, {ANY, ANY, 2}},
    {"pts", F64, 2, OUT | FLAT, {VAR(0), 2}},
}};

PyObject *lookup(PyObject *self, PyObject *args)
{
    PyObject *o[2];
    double pad, step;
    Args a;
    Lens lens;
    if (!PyArg_ParseTuple(args, "OddO", &o[0], &pad, &step, &o[1]) || !acquire(&LOOKUP, o, &a)
        || !lens_of(&a, 0, pad, step, &lens))
        return NULL;
    lens_points(&lens, dbl(&a, 1), a.var[0]);
    release(&a);
    Py_RETURN_NONE;
}

/* measure(gray, quads, (along, across, cells), (halfwidth_q, max_half_px), (plateau_min_q, min_contrast,
 *         max_offset), (to_ideal, to_image, pad, step), out_pts, out_good, plane): EdgeProfiles.measure,
 * the edge points through the lens's to_ideal table (to_image is not used) */
static const Spec MEASURE = {"measure", "nmpab", 8, {
    {"gray", GRAY, 2, IN, {0}},
    {"quads", F64, 3, IN, {VAR(0), 4, 2}},
    {"along", F64, 1, IN, {VAR(1)}},
    {"across", F64, 1, IN, {VAR(2)}},
    {"to_ideal", F32, 3, OPTIONAL, {VAR(3), VAR(4), 2}},
    {"to_image", F32, 3, OPTIONAL, {VAR(3), VAR(4), 2}},
    {"out_pts", F64, 4, OUT, {VAR(0), 4, VAR(1), 2}},
    {"out_good", U8, 3, OUT, {VAR(0), 4, VAR(1)}},
}};

PyObject *measure(PyObject *self, PyObject *args)
{
    PyObject *o[8];
    double hq, max_half, levels[3], pad, step;
    int cells, plane;
    Args a;
    Lens lens;
    Profiles pr;
    if (!PyArg_ParseTuple(args, "OO(OOi)(dd)(ddd)(OOdd)OOp", &o[0], &o[1], &o[2], &o[3], &cells, &hq, &max_half,
                          &levels[0], &levels[1], &levels[2], &o[4], &o[5], &pad, &step, &o[6], &o[7], &plane)
        || !acquire(&MEASURE, o, &a) || !lens_of(&a, 4, pad, step, &lens)
        || !profiles_of(&a, 2, 3, cells, hq, max_half, levels, plane, &pr))
        return NULL;
    Image im = image_of(&a, 0);
    int fine;
    Py_BEGIN_ALLOW_THREADS
    fine = measure_faces(&im, cdbl(&a, 1), a.var[0], &pr, &lens, dbl(&a, 6), u8(&a, 7));
    Py_END_ALLOW_THREADS
    release(&a);
    if (!fine)
        return PyErr_NoMemory();
    Py_RETURN_NONE;
}

/* fit(pts, good, out_c, out_d, out_w, out_r): EdgeFit (lines through (n, 4, m, 2) edge points,
 * one round of outlier rejection at 3x the median distance, then the kept points' distances) */
static const Spec FIT = {"fit", "nm", 6, {
    {"pts", F64, 4, IN, {VAR(0), 4, VAR(1), 2}},
    {"good", U8, 3, IN, {VAR(0), 4, VAR(1)}},
    {"out_c", F64, 3, OUT, {VAR(0), 4, 2}},
    {"out_d", F64, 3, OUT, {VAR(0), 4, 2}},
    {"out_w", F64, 3, OUT, {VAR(0), 4, VAR(1)}},
    {"out_r", F64, 3, OUT, {VAR(0), 4, VAR(1)}},
}};

PyObject *fit(PyObject *self, PyObject *args)
{
    PyObject *o[6];
    Args a;
    if (!PyArg_ParseTuple(args, "OOOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5]) || !acquire(&FIT, o, &a))
        return NULL;
    Py_ssize_t n = a.var[0], m = a.var[1];
    if (n > 0 && (m < 1 || m > MAX_SAMPLES))
        return input_error(&a, "pts", "%zd points an edge, not 1 to %d", m, MAX_SAMPLES), NULL;
    int fine = 1;
    if (n > 0) {
        Py_BEGIN_ALLOW_THREADS
        fine = fit_edges(cdbl(&a, 0), u8(&a, 1), 4 * n, m, dbl(&a, 2), dbl(&a, 3), dbl(&a, 4), dbl(&a, 5));
        Py_END_ALLOW_THREADS
    }
    release(&a);
    if (!fine)
        return PyErr_NoMemory();
    Py_RETURN_NONE;
}

/* corners(c, d, w, fallback, out): EdgeFit.corners -- corner k where edges k-1 and k cross, when both
 * kept >= 4 points and are far from parallel, else the fallback's */
static const Spec CORNERS = {"corners", "nm", 5, {
    {"c", F64, 3, IN, {VAR(0), 4, 2}},
    {"d", F64, 3, IN, {VAR(0), 4, 2}},
    {"w", F64, 3, IN, {VAR(0), 4, VAR(1)}},
    {"fallback", F64, 3, IN, {VAR(0), 4, 2}},
    {"out", F64, 3, OUT, {VAR(0), 4, 2}},
}};

PyObject *corners(PyObject *self, PyObject *args)
{
    PyObject *o[5];
    Args a;
    if (!PyArg_ParseTuple(args, "OOOOO", &o[0], &o[1], &o[2], &o[3], &o[4]) || !acquire(&CORNERS, o, &a))
        return NULL;
    corners_of(cdbl(&a, 0), cdbl(&a, 1), cdbl(&a, 2), a.var[0], a.var[1], cdbl(&a, 3), dbl(&a, 4));
    release(&a);
    Py_RETURN_NONE;
}

/* refine_pass(gray, quads, fallback, (along, across, cells), (halfwidth_q, max_half_px), (plateau_min_q,
 *             min_contrast, max_offset), (to_ideal, to_image, pad, step), (pts, good, c, d, w, r, ideal, image),
 *             plane): one edge pass of MarkerDetector.track in one call -- measure (through the lens), fit,
 * corners (ideal, `fallback` where an edge pair does not cross), and the corners back through the lens (image) */
static const Spec REFINE_PASS = {"refine_pass", "nmpab", 15, {
    {"gray", GRAY, 2, IN, {0}},
    {"quads", F64, 3, IN, {VAR(0), 4, 2}},
    {"fallback", F64, 3, IN, {VAR(0), 4, 2}},
    {"along", F64, 1, IN, {VAR(1)}},
    {"across", F64, 1, IN, {VAR(2)}},
    {"to_ideal", F32, 3, OPTIONAL, {VAR(3), VAR(4), 2}},
    {"to_image", F32, 3, OPTIONAL, {VAR(3), VAR(4), 2}},
    {"out_pts", F64, 4, OUT, {VAR(0), 4, VAR(1), 2}},
    {"out_good", U8, 3, OUT, {VAR(0), 4, VAR(1)}},
    {"out_c", F64, 3, OUT, {VAR(0), 4, 2}},
    {"out_d", F64, 3, OUT, {VAR(0), 4, 2}},
    {"out_w", F64, 3, OUT, {VAR(0), 4, VAR(1)}},
    {"out_r", F64, 3, OUT, {VAR(0), 4, VAR(1)}},
    {"out_ideal", F64, 3, OUT, {VAR(0), 4, 2}},
    {"out_image", F64, 3, OUT, {VAR(0), 4, 2}},
}};

PyObject *refine_pass(PyObject *self, PyObject *args)
{
    PyObject *o[15];
    double hq, max_half, levels[3], pad, step;
    int cells, plane;
    Args a;
    Lens lens_i, lens_o;
    Profiles pr;
    if (!PyArg_ParseTuple(args, "OOO(OOi)(dd)(ddd)(OOdd)(OOOOOOOO)p", &o[0], &o[1], &o[2], &o[3], &o[4], &cells, &hq,
                          &max_half, &levels[0], &levels[1], &levels[2], &o[5], &o[6], &pad, &step, &o[7], &o[8], &o[9],
                          &o[10], &o[11], &o[12], &o[13], &o[14], &plane)
        || !acquire(&REFINE_PASS, o, &a) || !lens_of(&a, 5, pad, step, &lens_i) || !lens_of(&a, 6, pad, step, &lens_o)
        || !profiles_of(&a, 3, 4, cells, hq, max_half, levels, plane, &pr))
        return NULL;
    Image im = image_of(&a, 0);
    int fine;
    Py_BEGIN_ALLOW_THREADS
    fine = one_pass(&im, cdbl(&a, 1), a.var[0], &pr, &lens_i, &lens_o, cdbl(&a, 2), dbl(&a, 7), u8(&a, 8), dbl(&a, 9),
                    dbl(&a, 10), dbl(&a, 11), dbl(&a, 12), dbl(&a, 13), dbl(&a, 14));
    Py_END_ALLOW_THREADS
    release(&a);
    if (!fine)
        return PyErr_NoMemory();
    Py_RETURN_NONE;
}

/* track_passes(gray, quads, (c_along, c_across, cells), (c_halfwidth_q, c_max_half), (f_along, f_across, cells),
 *              (f_halfwidth_q, f_max_half), passes, (plateau_min_q, min_contrast, max_offset),
 *              (to_ideal, to_image, pad, step), (corner_gain, sigma_floor), (out_image, out_ideal, out_stats)):
 * MarkerDetector.track's edge work in one call -- the wide coarse pass from the predicted corners
 * (their fallback: themselves through the lens), `passes` fine ones, each from the last, and per face
 * (out_stats, n x 6): the fewest points an edge kept after the coarse pass and after the last, the
 * largest edge RMS about its line (EdgeFit.edge_rms_px), the corners' largest move over the fine
 * passes, the coarse quad's mean side, and the corner noise (EdgeFit.corner_sigma_px). The same
 * steps as the Python path's refine_pass calls and numpy checks, without their per-call cost. */
static const Spec TRACK_PASSES = {"track_passes", "nmpqrab", 11, {
    {"gray", GRAY, 2, IN, {0}},
    {"quads", F64, 3, IN, {VAR(0), 4, 2}},
    {"coarse along", F64, 1, IN, {VAR(1)}},
    {"coarse across", F64, 1, IN, {VAR(2)}},
    {"fine along", F64, 1, IN, {VAR(3)}},
    {"fine across", F64, 1, IN, {VAR(4)}},
    {"to_ideal", F32, 3, OPTIONAL, {VAR(5), VAR(6), 2}},
    {"to_image", F32, 3, OPTIONAL, {VAR(5), VAR(6), 2}},
    {"out_image", F64, 3, OUT, {VAR(0), 4, 2}},
    {"out_ideal", F64, 3, OUT, {VAR(0), 4, 2}},
    {"out_stats", F64, 2, OUT, {VAR(0), 6}},
}};

PyObject *track_passes(PyObject *self, PyObject *args)
{
    PyObject *o[11];
    double c_hq, c_max, f_hq, f_max, levels[3], pad, step, gain, floor_px;
    int passes, c_cells, f_cells;
    Args a;
    Lens lens_i, lens_o;
    Profiles prc, prf;
    if (!PyArg_ParseTuple(args, "OO(OOi)(dd)(OOi)(dd)i(ddd)(OOdd)(dd)(OOO)", &o[0], &o[1], &o[2], &o[3], &c_cells,
                          &c_hq, &c_max, &o[4], &o[5], &f_cells, &f_hq, &f_max, &passes, &levels[0], &levels[1],
                          &levels[2], &o[6], &o[7], &pad, &step, &gain, &floor_px, &o[8], &o[9], &o[10])
        || !acquire(&TRACK_PASSES, o, &a) || !lens_of(&a, 6, pad, step, &lens_i) || !lens_of(&a, 7, pad, step, &lens_o)
        || !profiles_of(&a, 2, 3, c_cells, c_hq, c_max, levels, 0, &prc)
        || !profiles_of(&a, 4, 5, f_cells, f_hq, f_max, levels, 0, &prf)
        || !check_count(&a, "passes", passes, 1, MAX_PASSES) || !check_range(&a, "corner_gain", gain, 0.0, 1e6)
        || !check_range(&a, "sigma_floor", floor_px, 0.0, 1e6))
        return NULL;
    const Image im = image_of(&a, 0);
    Py_ssize_t n = a.var[0], mc = prc.m, mf = prf.m;
    const double *quads = cdbl(&a, 1);
    double *image = dbl(&a, 8), *ideal = dbl(&a, 9), *stats = dbl(&a, 10);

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
    release(&a);
    if (!fine)
        return PyErr_NoMemory();
    Py_RETURN_NONE;
}

/* sides(quads, out): each quad's (n, 4, 2) side lengths (n, 4), side k from corner k to corner k + 1
 * (detect.foreshortening and the trackers' face-size checks: ~8 array calls a use in numpy) */
static const Spec SIDES = {"sides", "n", 2, {
    {"quads", F64, 3, IN, {VAR(0), 4, 2}},
    {"out", F64, 2, OUT, {VAR(0), 4}},
}};

PyObject *sides(PyObject *self, PyObject *args)
{
    PyObject *o[2];
    Args a;
    if (!PyArg_ParseTuple(args, "OO", &o[0], &o[1]) || !acquire(&SIDES, o, &a))
        return NULL;
    const double *q = cdbl(&a, 0);
    double *out = dbl(&a, 1);
    for (Py_ssize_t i = 0; i < a.var[0]; i++)
        for (int k = 0; k < 4; k++) {
            const double *p = q + 8 * i + 2 * k, *b = q + 8 * i + 2 * ((k + 1) % 4);
            double dx = b[0] - p[0], dy = b[1] - p[1];
            out[4 * i + k] = sqrt(dx * dx + dy * dy);
        }
    release(&a);
    Py_RETURN_NONE;
}
