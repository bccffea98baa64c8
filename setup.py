"""Only the compiled kernel lives here; everything else is in pyproject.toml.

The extension is optional: without a C compiler and the Python headers the install still
succeeds and vision/edges.py runs its numpy code instead (slower: see movitd/vision/kernels/).

MOVITD_SANITIZE=1 builds it with AddressSanitizer and UndefinedBehaviorSanitizer instead, for the
kernel's tests and fuzz (.ci/run; bench/fuzz_kernel.py): build it apart from the normal build,

    MOVITD_SANITIZE=1 python setup.py build_ext -b build/asan -t build/asan-tmp

and run python with LD_PRELOAD=$(gcc -print-file-name=libasan.so) and MOVITD_KERNEL_DIR=build/asan
(tests/kernel_build.py loads that build in place of the package's).
"""

import os
from glob import glob

from setuptools import Extension, setup

SOURCES = sorted(glob("movitd/vision/kernels/*.c"))
# hidden: the kernel's own functions (`code`, `fit`, ...) are no symbols another library can
# clash with or interpose, so they inline across each file as they did in one
FLAGS = ["-O3", "-fvisibility=hidden"]
if os.environ.get("MOVITD_SANITIZE") == "1":
    # every report fatal: a fuzz case that trips UBSan fails its test instead of printing and going on
    FLAGS = ["-O1", "-g", "-fno-omit-frame-pointer", "-fsanitize=address,undefined",
             "-fno-sanitize-recover=all", "-fvisibility=hidden"]
    LINK = ["-fsanitize=address,undefined"]
else:
    LINK = []

setup(ext_modules=[Extension("movitd.vision._kernels", SOURCES, depends=["movitd/vision/kernels/kernels.h"],
                             optional=True, extra_compile_args=FLAGS, extra_link_args=LINK)])
