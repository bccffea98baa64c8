"""Which build of the compiled kernel the tests run: the package's, or the sanitizer build.

With MOVITD_KERNEL_DIR set (the build dir of `MOVITD_SANITIZE=1 setup.py build_ext -b DIR`, see
setup.py), the extension found under it is loaded as movitd.vision._kernels before vision/edges.py
imports it, so every caller runs that build. Loaded as a pytest plugin (`-p kernel_build`, with
tests/ on the path) it does this before any test module is collected; the kernel tests'
subprocesses import it first for the same reason.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path


def load() -> str | None:
    """The sanitizer build's path when MOVITD_KERNEL_DIR names one (then loaded), else None."""
    where = os.environ.get("MOVITD_KERNEL_DIR")
    if not where:
        return None
    found = sorted(Path(where).glob("movitd/vision/_kernels*.so"))
    if not found:
        raise RuntimeError(f"MOVITD_KERNEL_DIR={where}: no movitd/vision/_kernels*.so under it (build it first)")
    import movitd.vision
    if "movitd.vision.edges" in sys.modules:
        raise RuntimeError("vision/edges.py was imported before the sanitizer build could be put in its place")
    spec = importlib.util.spec_from_file_location("movitd.vision._kernels", found[0])
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules["movitd.vision._kernels"] = module
    movitd.vision._kernels = module
    return str(found[0])


LOADED = load()
