from __future__ import annotations

import pytest

from scanner.errors import BadParameter
from scanner.model import Rejected
from scanner.payload import compile_id_pattern, escape_text, validate_payload

DEFAULT = compile_id_pattern()


@pytest.mark.parametrize("text", ["SB-000123", "a", "A.b_c:d-e", "x" * 64])
def test_accepts_ids(text: str) -> None:
    assert validate_payload(text, DEFAULT) == text


@pytest.mark.parametrize("text,reason", [
    ("", "empty payload"),
    ("x" * 65, "does not match"),
    ("x" * 300, "too long"),
    ("../../etc/passwd", "does not match"),
    ("<script>alert(1)</script>", "does not match"),
    ("SB 1", "does not match"),
    ("SB-1\n", "does not match"),
    ("ab\x00cd", "NUL"),
    ("Stück", "does not match"),
])
def test_rejects_with_reason(text: str, reason: str) -> None:
    r = validate_payload(text, DEFAULT)
    assert isinstance(r, Rejected) and reason in r.reason


def test_rejected_text_is_escaped_and_truncated() -> None:
    r = validate_payload("<b>\x1b[31m/../é\u2603" + "y" * 100, DEFAULT)
    assert isinstance(r, Rejected)
    assert all(0x20 <= ord(c) < 0x7F for c in r.text)
    for ch in "<>/\x1b":
        assert ch not in r.text
    assert "\\x3c" in r.text and "\\u2603" in r.text and "(+" in r.text


def test_escape_keeps_plain_text() -> None:
    assert escape_text("SB-1") == "SB-1"


def test_custom_pattern() -> None:
    policy = compile_id_pattern(r"^SB-\d{6}$")
    assert validate_payload("SB-000001", policy) == "SB-000001"
    assert isinstance(validate_payload("XX-000001", policy), Rejected)


def test_bad_pattern_is_bad_parameter() -> None:
    with pytest.raises(BadParameter, match="not a valid regular expression"):
        compile_id_pattern("([unclosed")
