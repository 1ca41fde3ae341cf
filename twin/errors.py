"""Error texts for the one-line messages every layer gives."""

from __future__ import annotations


def one_line(error: BaseException) -> str:
    """`error`'s kind and the first line of its message (at most 160 characters)."""
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0][:160]}" if text else type(error).__name__
