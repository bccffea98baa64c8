from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"
TESTDATA = SHARED / "testdata"


@pytest.fixture
def testdata() -> Path:
    """The real images of ../shared/testdata (never copied into the repository)."""
    if not TESTDATA.is_dir():
        pytest.skip(f"{TESTDATA} absent: the real test images live beside the checkout, not in it")
    return TESTDATA
