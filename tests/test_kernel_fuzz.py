"""Every entry point of the compiled kernel, fuzzed (tests/kernel_fuzz.py): whatever it is given --
NaN, infinities, huge or empty arrays, wrong dtypes or shapes, misaligned, strided, read-only or
aliased buffers -- it returns or raises ValueError, TypeError or OverflowError, and never crashes.
In CI this runs in the normal build and in the AddressSanitizer + UBSan build (.ci/run), where a
read outside a buffer or undefined behaviour aborts the run. MOVITD_FUZZ_EXAMPLES sets the cases
per entry point (bench/fuzz_kernel.py runs 20,000 and more for the notes)."""

from __future__ import annotations

import os
from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings

import kernel_fuzz
from movitd.vision import edges

EXAMPLES = int(os.environ.get("MOVITD_FUZZ_EXAMPLES", "300"))
pytestmark = pytest.mark.skipif(edges.compiled is None, reason="the compiled kernel is not built here")


@pytest.mark.parametrize("entry", sorted(kernel_fuzz.ENTRIES))
def test_an_entry_point_never_crashes_whatever_it_is_given(entry):
    outcomes: Counter = Counter()

    @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(kernel_fuzz.calls(entry))
    def one(case):
        outcomes[kernel_fuzz.call(edges.compiled, case)] += 1

    one()
    # the fuzz reaches the arithmetic, not only the checks at the door
    assert outcomes["ok"] >= EXAMPLES // 10, outcomes
    assert set(outcomes) - {"ok"} <= {"ValueError", "InputError", "TypeError", "OverflowError"}, outcomes


def test_every_entry_point_is_fuzzed():
    assert set(kernel_fuzz.ENTRIES) == {n for n in dir(edges.compiled) if not n.startswith("_") and n != "InputError"}


def test_the_sanitizer_build_is_the_one_under_test_when_asked():
    # .ci/run's sanitizer step sets MOVITD_KERNEL_DIR: the fuzz must not quietly run the package's build
    where = os.environ.get("MOVITD_KERNEL_DIR")
    if not where:
        pytest.skip("MOVITD_KERNEL_DIR not set: the package's build is under test")
    assert os.path.realpath(edges.compiled.__file__).startswith(os.path.realpath(where))
