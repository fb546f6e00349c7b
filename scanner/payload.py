"""QR payloads are untrusted input: validate them as product IDs, escape what we reject.

A payload becomes a product ID only if it matches the ID pattern in full (default
`DEFAULT_ID_PATTERN`). Anything else is reported with a reason and an escaped,
truncated copy that is safe for terminals, JSON, file names in logs and HTML.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from scanner.errors import BadParameter
from scanner.model import Rejected

DEFAULT_ID_PATTERN = r"^[A-Za-z0-9._:-]{1,64}$"
MAX_SHOWN_CHARS = 48


@dataclass(frozen=True)
class IdPolicy:
    """A compiled ID pattern. Build it with `compile_id_pattern`."""

    pattern: str
    regex: re.Pattern[str]


def compile_id_pattern(pattern: str = DEFAULT_ID_PATTERN) -> IdPolicy:
    """Compile `pattern`; a regex that does not compile is a `BadParameter`."""
    try:
        return IdPolicy(pattern, re.compile(pattern))
    except re.error as exc:
        raise BadParameter(f"--id-pattern {pattern!r} is not a valid regular expression: {exc}") from None


def escape_text(text: str, limit: int = MAX_SHOWN_CHARS) -> str:
    """Printable-ASCII rendering of `text`, truncated to `limit` characters plus an ellipsis.

    Non-printable and non-ASCII characters become \\xNN / \\uNNNN escapes, and the HTML
    metacharacters < > & " ' and the path separators / \\ are escaped too, so the result can
    be shown anywhere.
    """
    out = []
    for ch in text[:limit]:
        code = ord(ch)
        if 0x20 <= code < 0x7F and ch not in "<>&\"'/\\":
            out.append(ch)
        elif code <= 0xFF:
            out.append(f"\\x{code:02x}")
        elif code <= 0xFFFF:
            out.append(f"\\u{code:04x}")
        else:
            out.append(f"\\U{code:08x}")
    if len(text) > limit:
        out.append(f"...(+{len(text) - limit} chars)")
    return "".join(out)


def validate_payload(text: str, policy: IdPolicy) -> str | Rejected:
    """The product ID for `text`, or a `Rejected` naming why it is not one."""
    if not text:
        return Rejected("empty payload", "")
    if "\x00" in text:
        return Rejected("payload contains NUL", escape_text(text))
    if policy.regex.fullmatch(text) is None:
        reason = "payload too long" if len(text) > 256 else f"payload does not match id pattern {policy.pattern}"
        return Rejected(reason, escape_text(text))
    return text
