/* The code check: the cells under each quad read against the marker's expected black and white
 * (MarkerDetector.code_matches, vision/detect.py). Each sample lies inside its quad, as the cell
 * weights are convex (checked at the door): a quad inside the frame is read without clamping, any
 * other (a corner past the border, or not finite: a prediction that diverged) through sample(),
 * which clamps to the frame and reads NaN as no value (no match). */
#include "kernels.h"

#define INSIDE_MARGIN_PX 1e-4  /* the weights' rounding keeps a sample this close to its quad's hull */

static int quad_inside(const double *q, Py_ssize_t w, Py_ssize_t h)
{
    /* every corner finite and inside the frame with a pixel to spare for the right and lower taps */
    double xmax = (double)(w - 1) - INSIDE_MARGIN_PX, ymax = (double)(h - 1) - INSIDE_MARGIN_PX;
    int inside = 1;
    for (int k = 0; k < 4; k++)
        inside &= q[2 * k] >= 0.0 && q[2 * k] < xmax && q[2 * k + 1] >= 0.0 && q[2 * k + 1] < ymax;
    return inside;
}

/* code(gray, quads, weights, expect, min_contrast, max_wrong, out): MarkerDetector.code_matches --
 * the cells under each quad (samples placed by the bilinear `weights` (S, 4) of its corners, S / cells
 * per cell) against the expected white (1) / black (0) cells (n, cells) */
static const Spec CODE = {"code", "nsc", 5, {
    {"gray", GRAY, 2, IN, {0}},
    {"quads", F64, 3, IN, {VAR(0), 4, 2}},
    {"weights", F64, 2, IN, {VAR(1), 4}},
    {"expect", U8, 2, IN, {VAR(0), VAR(2)}},
    {"out", U8, 1, OUT, {VAR(0)}},
}};

PyObject *code(PyObject *self, PyObject *args)
{
    PyObject *o[5];
    double min_contrast;
    int max_wrong;
    Args a;
    if (!PyArg_ParseTuple(args, "OOOOdiO", &o[0], &o[1], &o[2], &o[3], &min_contrast, &max_wrong, &o[4])
        || !acquire(&CODE, o, &a) || !check_finite(&a, "min_contrast", min_contrast))
        return NULL;
    Py_ssize_t n = a.var[0], S = a.var[1], cells = a.var[2];
    if (cells < 1 || S % cells)
        return input_error(&a, "expect", "%zd cells for %zd samples: not a whole number per cell", cells, S), NULL;
    const double *WT = cdbl(&a, 2);
    int convex = 1;  /* (no branch in the loop: it runs on every call, over the same detector's weights) */
    for (Py_ssize_t s = 0; s < S; s++) {
        const double *wt = WT + 4 * s;
        double sum = wt[0] + wt[1] + wt[2] + wt[3];
        convex &= (wt[0] >= 0.0) & (wt[1] >= 0.0) & (wt[2] >= 0.0) & (wt[3] >= 0.0) & (fabs(sum - 1.0) <= 1e-9);
    }
    if (!convex)
        return input_error(&a, "weights", "not every sample a convex combination of the corners"), NULL;
    const Image im = image_of(&a, 0);
    const unsigned char *img = im.img, *E = u8(&a, 3);
    Py_ssize_t h = im.h, w = im.w, stride = im.stride;
    const double *Q = cdbl(&a, 1);
    unsigned char *O = u8(&a, 4);
    Py_ssize_t per = S / cells;
    double *cell = (double *)malloc(sizeof(double) * (size_t)cells);
    if (!cell) {
        release(&a);
        return PyErr_NoMemory();
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        const double *q = Q + 8 * i;
        const unsigned char *e = E + i * cells;
        double white = 0.0, black = 0.0;
        Py_ssize_t nw = 0, nb = 0;
        /* a quad inside the frame with a pixel to spare is read without clamping, in 16-bit fixed
         * point as measure_faces reads profiles (sample()'s checks were two thirds of this call) */
        int inside = quad_inside(q, w, h);
        for (Py_ssize_t c = 0; c < cells; c++) {
            double sum = 0.0;
            for (Py_ssize_t s = 0; s < per; s++) {
                const double *wt = WT + 4 * (c * per + s);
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
    release(&a);
    Py_RETURN_NONE;
}
