"""Only the compiled edge kernel lives here; everything else is in pyproject.toml.

The extension is optional: without a C compiler and the Python headers the install still
succeeds and vision/edges.py runs its numpy code instead (slower: see vision/_kernels.c).
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("movitd.vision._kernels", ["movitd/vision/_kernels.c"], optional=True,
                             extra_compile_args=["-O3"])])
