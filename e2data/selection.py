"""Parsing of the selection options every conversion shares: ``--episodes a:b`` and ``--shard i/n``.

A leaf module (it imports only ``errors``), so converters and commands can use it without importing the
pipeline.
"""

from __future__ import annotations

from .errors import E2DataError


def parse_range(text: str | None) -> slice:
    """'0:100', ':10', '10:' -> slice over item ordinals; a bare 'N' means the first N (':N')."""
    if text is None or text == "":
        return slice(None)
    try:
        if ":" in text:
            a, b = text.split(":", 1)
            return slice(int(a) if a else None, int(b) if b else None)
        return slice(0, int(text))
    except ValueError:
        raise E2DataError(f"--episodes {text!r}: expected a range like 0:100, :10, 10: or a count N (= 0:N)") from None


def parse_shard(text: str | None) -> tuple[int, int]:
    """'i/n' with 0 <= i < n."""
    if not text:
        return (0, 1)
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise E2DataError(f"--shard {text!r}: expected i/n, e.g. 0/4") from None
    if n < 1 or not 0 <= i < n:
        raise E2DataError(f"--shard {text!r}: expected 0 <= i < n")
    return (i, n)
