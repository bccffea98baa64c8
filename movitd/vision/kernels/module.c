/* The kernel's method table: one extension (movitd.vision._kernels) from the domain files
 * kernels.h lists. */
#include "kernels.h"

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

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels",
                                    "The per-frame arithmetic of vision/edges.py and vision/pose.py, compiled.", -1, methods};

PyMODINIT_FUNC PyInit__kernels(void)
{
    PyObject *m = PyModule_Create(&module);
    if (!m)
        return NULL;
    /* what every entry point raises for an argument its arithmetic cannot take (a ValueError) */
    InputError = PyErr_NewExceptionWithDoc("movitd.vision._kernels.InputError",
                                           "An argument the compiled kernel refuses: wrong type, shape, alignment or value.",
                                           PyExc_ValueError, NULL);
    if (!InputError || PyModule_AddObjectRef(m, "InputError", InputError) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
