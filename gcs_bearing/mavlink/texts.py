"""STATUSTEXT: a vehicle's text messages, their chunks joined (sans-IO).

A text longer than one STATUSTEXT's 50 characters comes as chunks sharing a non-zero
``id``, numbered by ``chunk_seq``; the last chunk is shorter than 50 characters. A chunk
out of order starts the text again; a text stops at 32 chunks, and at most 8 unfinished
texts are kept.
"""

from __future__ import annotations

from typing import Any

__all__ = ["TextChunks", "statustext"]


def statustext(msg: Any) -> str:
    """The text of one STATUSTEXT, its NUL padding removed."""
    text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
    return str(text).rstrip("\x00")


class TextChunks:
    """The vehicle's unfinished chunked texts."""

    __slots__ = ("_open",)

    def __init__(self) -> None:
        self._open: dict[int, tuple[int, list[str]]] = {}

    def add(self, msg: Any) -> str | None:
        """One STATUSTEXT: the whole text when it is complete, else None."""
        text = statustext(msg)
        chunk_id = getattr(msg, "id", 0)
        if chunk_id == 0:
            return text
        seq, parts = self._open.get(chunk_id, (-1, []))
        if msg.chunk_seq != seq + 1:
            parts = []
        parts.append(text)
        if len(text) < 50 or len(parts) >= 32:
            self._open.pop(chunk_id, None)
            return "".join(parts)
        if len(self._open) > 8:
            self._open.clear()
        self._open[chunk_id] = (msg.chunk_seq, parts)
        return None
