"""One line of an exception, for the project's one-line refusals."""

from __future__ import annotations


def first_line(err: BaseException, limit: int | None = None) -> str:
    """The first non-empty line of ``str(err)`` (at most ``limit`` characters), or the
    exception's type name when it has no message (an empty message has no first line)."""
    for line in str(err).splitlines():
        if line.strip():
            return line.strip()[:limit]
    return type(err).__name__
