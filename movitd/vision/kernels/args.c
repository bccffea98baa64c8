/* The argument specs' one acquisition path: every array argument of every entry point is taken
 * here, checked against its Arg, and released by release() (or on the first violation, with an
 * InputError naming the function and the argument). */
#include "kernels.h"

#include <stdarg.h>
#include <stdio.h>

PyObject *InputError;

static const char *type_name(char type)
{
    switch (type) {
    case F64: return "float64";
    case F32: return "float32";
    case U8: return "uint8 or bool";
    case I64: return "int64";
    default: return "uint8 frame";
    }
}

static int format_is(const char *fmt, char type, Py_ssize_t itemsize)
{
    /* the buffer's struct format is the element type: native or little-endian ('=', '<', '@' prefixes) */
    if (!fmt)
        fmt = "B";
    if (*fmt == '@' || *fmt == '=' || *fmt == '<')
        fmt++;
    if (!fmt[0] || fmt[1])
        return 0;
    switch (type) {
    case F64: return fmt[0] == 'd' && itemsize == 8;
    case F32: return fmt[0] == 'f' && itemsize == 4;
    case U8: return (fmt[0] == 'B' || fmt[0] == '?') && itemsize == 1;
    case I64: return (fmt[0] == 'q' || fmt[0] == 'l') && itemsize == 8;
    default: return fmt[0] == 'B' && itemsize == 1;
    }
}

void release(Args *a)
{
    for (int i = 0; i < a->spec->count; i++)
        if (a->held[i]) {
            PyBuffer_Release(&a->view[i]);
            a->held[i] = 0;
        }
}

int input_error(const Args *a, const char *arg, const char *fmt, ...)
{
    va_list va;
    va_start(va, fmt);
    PyObject *msg = PyUnicode_FromFormatV(fmt, va);
    va_end(va);
    release((Args *)a);
    if (msg) {
        PyErr_Format(InputError, "%s: %s: %U", a->spec->func, arg, msg);
        Py_DECREF(msg);
    }
    return 0;
}

static void expected_shape(const Args *a, const Arg *g, char *out, size_t size)
{
    /* "(n=2, 4, 2)": the spec's shape with its named sizes, and their values where known */
    size_t used = (size_t)snprintf(out, size, "(");
    for (int d = 0; d < g->ndim && used < size; d++) {
        Py_ssize_t s = g->shape[d];
        const char *sep = d ? ", " : "";
        if (s >= 0)
            used += (size_t)snprintf(out + used, size - used, "%s%zd", sep, s);
        else if (s == ANY)
            used += (size_t)snprintf(out + used, size - used, "%s*", sep);
        else if (a->var[-2 - s] >= 0)
            used += (size_t)snprintf(out + used, size - used, "%s%c=%zd", sep, a->spec->vars[-2 - s], a->var[-2 - s]);
        else
            used += (size_t)snprintf(out + used, size - used, "%s%c", sep, a->spec->vars[-2 - s]);
    }
    if (used < size)
        snprintf(out + used, size - used, g->ndim == 1 ? ",)" : ")");
}

static void actual_shape(const Py_buffer *v, char *out, size_t size)
{
    size_t used = (size_t)snprintf(out, size, "(");
    for (int d = 0; d < v->ndim && used < size; d++)
        used += (size_t)snprintf(out + used, size - used, "%s%zd", d ? ", " : "", v->shape[d]);
    if (used < size)
        snprintf(out + used, size - used, v->ndim == 1 ? ",)" : ")");
}

static int bind(Args *a, Py_ssize_t want, Py_ssize_t got)
{
    /* a dimension against its spec: a fixed size, any, or a named size bound by its first use */
    if (want >= 0)
        return got == want;
    if (want == ANY)
        return 1;
    Py_ssize_t *var = &a->var[-2 - want];
    if (*var < 0)
        *var = got;
    return *var == got;
}

static void span(const Py_buffer *v, const char **lo, const char **hi)
{
    /* the bytes a buffer covers (a frame's rows may be strided, even backwards) */
    const char *b = (const char *)v->buf;
    if (v->ndim == 2 && v->strides && v->strides[1] == 1 && v->shape[0] > 0) {
        Py_ssize_t last = (v->shape[0] - 1) * v->strides[0];
        *lo = b + (last < 0 ? last : 0);
        *hi = b + (last > 0 ? last : 0) + v->shape[1];
    } else {
        *lo = b;
        *hi = b + v->len;
    }
}

int acquire(const Spec *s, PyObject *const *objs, Args *a)
{
    a->spec = s;
    memset(a->held, 0, sizeof a->held);
    for (int i = 0; i < MAX_VARS; i++)
        a->var[i] = -1;
    char want[96], got[96];
    for (int i = 0; i < s->count; i++) {
        const Arg *g = &s->args[i];
        int out = g->flags & OUT;
        if (objs[i] == Py_None) {
            if (g->flags & OPTIONAL)
                continue;
            return input_error(a, g->name, "None where a %s array is needed", type_name(g->type));
        }
        int flags = g->type == GRAY ? PyBUF_RECORDS_RO : (PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (out ? PyBUF_WRITABLE : 0));
        Py_buffer *v = &a->view[i];
        if (PyObject_GetBuffer(objs[i], v, flags) < 0) {
            PyErr_Clear();
            return input_error(a, g->name, g->type == GRAY ? "not a 2-d uint8 frame with contiguous rows"
                               : out ? "not a writable C-contiguous %s array" : "not a C-contiguous %s array",
                               type_name(g->type));
        }
        a->held[i] = 1;
        if (!format_is(v->format, g->type, v->itemsize))
            return input_error(a, g->name, "%s expected, got format '%s'", type_name(g->type), v->format ? v->format : "B");
        if (g->type == GRAY) {
            if (v->ndim != 2 || v->strides[1] != 1)
                return input_error(a, g->name, "not a 2-d uint8 frame with contiguous rows");
            if (v->shape[0] < 1 || v->shape[1] < 1)
                return input_error(a, g->name, "an empty frame (%zd x %zd)", v->shape[1], v->shape[0]);
            continue;
        }
        if (g->flags & FLAT) {
            /* any shape with the spec's element count (and, past one dimension, its last): a vector the
             * callers hold as (3,) or (3, 1), one face's corners as (4, 2) or (1, 4, 2); a named size in
             * the spec is what the count leaves for it */
            Py_ssize_t count = v->len / v->itemsize, fixed = 1, named = ANY;
            for (int d = 0; d < g->ndim; d++) {
                if (g->shape[d] >= 0)
                    fixed *= g->shape[d];
                else if (g->shape[d] != ANY)
                    named = g->shape[d];
            }
            int fine = fixed > 0 && count % fixed == 0 && (named != ANY || count == fixed)
                       && (g->ndim < 2 || (v->ndim >= 1 && v->shape[v->ndim - 1] == g->shape[g->ndim - 1]))
                       && (named == ANY || bind(a, named, count / fixed));
            if (!fine) {
                expected_shape(a, g, want, sizeof want);
                actual_shape(v, got, sizeof got);
                return input_error(a, g->name, "%zd elements laid out as %s expected, got %s", count, want, got);
            }
        } else {
            int fine = v->ndim == g->ndim;
            for (int d = 0; d < g->ndim && fine; d++)
                fine = bind(a, g->shape[d], v->shape[d]);
            if (!fine) {
                expected_shape(a, g, want, sizeof want);
                actual_shape(v, got, sizeof got);
                return input_error(a, g->name, "shape %s expected, got %s", want, got);
            }
        }
        if (v->len > 0 && (uintptr_t)v->buf % (uintptr_t)v->itemsize)
            return input_error(a, g->name, "not aligned to its %zd-byte elements", v->itemsize);
    }
    /* an output shares no byte with any other argument: the arithmetic reads its inputs after it
     * writes its outputs (and a fused in/out argument is declared once, as an output) */
    for (int i = 0; i < s->count; i++) {
        if (!a->held[i] || !(s->args[i].flags & OUT) || a->view[i].len == 0)
            continue;
        const char *lo, *hi;
        span(&a->view[i], &lo, &hi);
        for (int j = 0; j < s->count; j++) {
            if (j == i || !a->held[j] || a->view[j].len == 0)
                continue;
            const char *lo2, *hi2;
            span(&a->view[j], &lo2, &hi2);
            if (lo < hi2 && lo2 < hi)
                return input_error(a, s->args[i].name, "shares memory with %s", s->args[j].name);
        }
    }
    return 1;
}

int finite_all(const double *x, Py_ssize_t count)
{
    /* no NaN and no infinity (x - x is 0 for every finite x, NaN otherwise) */
    double acc = 0.0;
    for (Py_ssize_t i = 0; i < count; i++)
        acc += x[i] - x[i];
    return acc == 0.0;
}

int finite_arg(Args *a, int i)
{
    if (!a->held[i] || finite_all((const double *)a->view[i].buf, a->view[i].len / 8))
        return 1;
    return input_error(a, a->spec->args[i].name, "not finite (a NaN or an infinity)");
}

int check_finite(Args *a, const char *name, double value)
{
    if (isfinite(value))
        return 1;
    return input_error(a, name, value != value ? "not finite (NaN)" : "not finite (an infinity)");
}

int check_range(Args *a, const char *name, double value, double lo, double hi)
{
    if (value >= lo && value <= hi)
        return 1;
    PyObject *v = PyFloat_FromDouble(value), *l = PyFloat_FromDouble(lo), *h = PyFloat_FromDouble(hi);
    input_error(a, name, "%R outside [%R, %R]", v, l, h);
    Py_XDECREF(v);
    Py_XDECREF(l);
    Py_XDECREF(h);
    return 0;
}

int check_count(Args *a, const char *name, long value, long lo, long hi)
{
    if (value >= lo && value <= hi)
        return 1;
    return input_error(a, name, "%ld outside [%ld, %ld]", value, lo, hi);
}

int lens_of(Args *a, int i, double pad, double step, Lens *lens)
{
    /* the lens (LensMap's table, pad and step) whose table is argument i (None: no lens) */
    if (!check_finite(a, "lens pad", pad) || !check_range(a, "lens step", step, 1e-6, 1e6))
        return 0;
    lens->pad = pad;
    lens->step = step;
    int e;
    lens->inv_step = frexp(step, &e) == 0.5 ? 1.0 / step : 0.0;
    lens->table = NULL;
    if (!a->held[i])
        return 1;
    const Py_buffer *v = &a->view[i];
    if (v->shape[0] < 1 || v->shape[1] < 1)
        return input_error(a, a->spec->args[i].name, "an empty table");
    lens->table = (const float *)v->buf;
    lens->rows = v->shape[0];
    lens->cols = v->shape[1];
    return 1;
}
