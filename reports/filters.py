"""Jinja filters of the report templates: Markdown escaping and PNG data URIs."""

from __future__ import annotations

import base64
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any


def markdown_text(text: str) -> str:
    """``text`` safe inside a Markdown paragraph or table cell: one line, no markup of its own.

    Links and images are broken up (``](``, ``][``) so that no text from the files can make the
    report load a resource; a lone bracket (``[s]``) stays as it is. Underscores stay unescaped:
    inside words (``Tr_10_90``, ``u_cmd``) CommonMark keeps them literal, and the raw Markdown stays
    readable.
    """
    for markup in ("\\", "|", "*", "`", "](", "]["):
        text = text.replace(markup, "\\" + markup)
    return " ".join(text.replace("<", "&lt;").split())


def markdown_code(text: str) -> str:
    """``text`` on one line as a Markdown code span, fenced with more backticks than any run inside."""
    text = " ".join(text.split())
    fence = "`" * (_longest_backtick_run(text) + 1)
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def png_data_uri(png: bytes) -> str:
    """A ``data:`` URI embedding PNG bytes (base64), for an ``<img src>``."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _longest_backtick_run(text: str) -> int:
    longest = current = 0
    for char in text:
        current = current + 1 if char == "`" else 0
        longest = max(longest, current)
    return longest


FILTERS: Mapping[str, Callable[..., Any]] = MappingProxyType(
    {"md": markdown_text, "md_code": markdown_code, "data_uri": png_data_uri}
)
"""The filters by the names the templates use."""
