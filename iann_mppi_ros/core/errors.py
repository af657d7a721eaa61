"""An exception as one line, for the project's one-line refusals."""

from __future__ import annotations


def _lines(err: BaseException) -> list[str]:
    return [line.strip() for line in str(err).splitlines() if line.strip()]


def first_line(err: BaseException, limit: int | None = None) -> str:
    """The first non-empty line of ``str(err)`` (at most ``limit`` characters), or the
    exception's type name when it has no message (an empty message has no first line)."""
    lines = _lines(err)
    return lines[0][:limit] if lines else type(err).__name__


def joined_lines(err: BaseException, max_parts: int = 3) -> str:
    """``err``'s text as one line of at most ``max_parts`` of its lines, with a count of the
    rest (torch's messages span several, one per mismatched tensor; some are empty); the
    type name when it has no message."""
    parts = _lines(err)
    if not parts:
        return type(err).__name__
    text = parts[0]
    for part in parts[1:max_parts]:
        text += (" " if text.endswith(":") else "; ") + part
    if len(parts) > max_parts:
        text += f" ({len(parts) - max_parts} more)"
    return text
