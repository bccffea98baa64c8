"""The state codes on the wire are docs/protocol.md's table (§2.7), both ways, and a name without a
code of its own travels as 255."""

from __future__ import annotations

import re
from pathlib import Path

from movitd.protocol import STATE_NAMES, STATE_OTHER, STATES, state_code

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def documented_states() -> dict[str, int]:
    text = DOC.read_text(encoding="utf-8")
    table = text[text.index("### 2.7 State codes"):]
    table = table[:table.index("\n\n", table.index("| code |"))]
    return {name: int(code) for code, name in re.findall(r"^\| (\d+) \| `([a-z-]+)` \|", table, re.M)}


def test_the_state_codes_are_the_documented_ones():
    documented = documented_states()
    assert len(documented) == 7
    assert STATES == documented
    assert STATE_NAMES == {code: name for name, code in documented.items()}


def test_a_state_without_a_code_travels_as_255():
    assert STATE_OTHER == 255 and state_code("calibrating") == 255 and state_code("source-ended") == 7
