"""The one validator of values a user gives: command-line options, ``--set`` values, files and API
arguments all go through these functions, so every bad value gets the same kind of message: what
was given, what was wrong with it, and what is valid.

Each function takes the raw value (text from the command line, or an already typed value from code),
the ``key`` that names it in messages (``--steps``, ``plant.dt``, ``lqr.Q``), and the valid range; it
returns the typed value or raises :class:`~common.errors.ConfigError`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from numbers import Complex
from pathlib import Path

from common.errors import ConfigError
from common.limits import MAX_LIST, MAX_SEED, MAX_TEXT, MAX_THREADS, MAX_VECTOR

_DECIMAL = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)
"""A plain decimal literal: ASCII digits, an optional point and exponent. Python's ``float`` and ``int``
also read ``1_0`` (as 10) and digits of other scripts (an Arabic-Indic one as 1): a value typed by a
person means what it shows, so those are refused."""
_INTEGER = re.compile(r"[+-]?[0-9]+", re.ASCII)
"""A plain integer literal: ASCII digits only."""


def _show(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _fmt(bound: float) -> str:
    if float(bound).is_integer() and abs(bound) < 1e15:
        return str(int(bound))
    return f"{bound:g}"


def _range_text(low: float | None, high: float | None, low_open: bool, high_open: bool, unit: str) -> str:
    if low is not None and high is not None:
        left, right = "(" if low_open else "[", ")" if high_open else "]"
        text = f" in {left}{_fmt(low)}, {_fmt(high)}{right}"
    elif low is not None:
        text = f" {'>' if low_open else '>='} {_fmt(low)}"
    elif high is not None:
        text = f" {'<' if high_open else '<='} {_fmt(high)}"
    else:
        text = ""
    return text + (f" ({unit})" if unit else "")


def _in_range(value: float, low: float | None, high: float | None, low_open: bool, high_open: bool) -> bool:
    if low is not None and (value < low or (low_open and value == low)):
        return False
    return not (high is not None and (value > high or (high_open and value == high)))


def number(
    value: object,
    key: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
) -> float:
    """A finite float in the given range (``low_open``: ``> low`` instead of ``>=``).

    Text must be a plain decimal literal (``2``, ``-0.5``, ``1e-3``: ASCII digits, no ``_``);
    booleans, NaN and infinities are refused.
    """
    expected = f"{key} must be a finite number{_range_text(low, high, low_open, high_open, unit)}"
    if isinstance(value, bool) or (isinstance(value, str) and not _DECIMAL.fullmatch(value.strip())):
        raise ConfigError(f"{expected}, got {_show(value)}")
    try:
        parsed = float(value.strip() if isinstance(value, str) else value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{expected}, got {_show(value)}") from None
    if not math.isfinite(parsed) or not _in_range(parsed, low, high, low_open, high_open):
        raise ConfigError(f"{expected}, got {_show(value)}")
    return parsed


def integer(
    value: object, key: str, *, low: int | None = None, high: int | None = None, unit: str = ""
) -> int:
    """An integer in ``[low, high]``; text must spell an integer in ASCII digits (``"3"``, not ``"3.0"``,
    ``"1e3"`` or ``"1_000"``)."""
    expected = f"{key} must be an integer{_range_text(low, high, False, False, unit)}"
    if isinstance(value, bool):
        raise ConfigError(f"{expected}, got {_show(value)}")
    if isinstance(value, int):
        parsed = value
    elif isinstance(value, float) and value.is_integer():
        parsed = int(value)
    elif isinstance(value, str) and len(value) <= 100 and _INTEGER.fullmatch(value.strip()):
        parsed = int(value.strip())
    else:
        raise ConfigError(f"{expected}, got {_show(value)}")
    if not _in_range(parsed, low, high, False, False):
        raise ConfigError(f"{expected}, got {_show(value)}")
    return parsed


def seed(value: object, key: str = "seed") -> int:
    """A seed: an integer in ``[0, 2**32 - 1]``."""
    return integer(value, key, low=0, high=MAX_SEED)


def threads(value: object, key: str = "--threads") -> int:
    """A thread count (torch threads, a Ray task's CPUs): an integer in ``[1, MAX_THREADS]``."""
    return integer(value, key, low=1, high=MAX_THREADS)


_TRUE, _FALSE = ("true", "1", "yes"), ("false", "0", "no")


def boolean(value: object, key: str) -> bool:
    """``true/false``, ``yes/no`` or ``1/0`` (any case), or a ``bool``."""
    if isinstance(value, bool):
        return value
    lowered = value.strip().lower() if isinstance(value, str) else None
    if lowered not in (*_TRUE, *_FALSE):
        raise ConfigError(f"{key} must be true or false, got {_show(value)}")
    return lowered in _TRUE


def text(value: object, key: str, *, max_len: int = MAX_TEXT) -> str:
    """A non-empty single-line string of at most ``max_len`` characters, stripped."""
    if not isinstance(value, str):
        raise ConfigError(f"{key} must be text, got {_show(value)}")
    stripped = value.strip()
    if not stripped or len(stripped) > max_len or any(ord(c) < 32 or c == "\x7f" for c in stripped):
        raise ConfigError(
            f"{key} must be non-empty text of at most {max_len} characters without control "
            f"characters, got {_show(value)}"
        )
    return stripped


def path(value: object, key: str) -> Path:
    """A file-system path: non-empty text without a NUL byte (the one character no path may hold)."""
    if isinstance(value, Path):
        value = str(value)
    if not isinstance(value, str) or not value or "\x00" in value:
        raise ConfigError(f"{key} must be a path (non-empty, without NUL bytes), got {_show(value)}")
    return Path(value)


def choice(value: object, key: str, choices: Sequence[str]) -> str:
    """One of ``choices`` (exact match after stripping)."""
    picked = value.strip() if isinstance(value, str) else value
    if picked not in choices:
        raise ConfigError(f"{key} must be one of {', '.join(choices)}, got {_show(value)}")
    return str(picked)


def _items(value: object, key: str, max_len: int, what: str) -> list[str]:
    """The items of a comma-separated list, strictly: no empty item, at most ``max_len`` items."""
    if isinstance(value, str):
        items = [part.strip() for part in value.split(",")]
        if items == [""]:
            raise ConfigError(f"{key} needs at least one {what}, got an empty value")
        if any(not item for item in items):
            raise ConfigError(f"{key} has an empty entry (two commas, or one at an end): {_show(value)}")
    elif isinstance(value, Iterable):
        items = [str(item).strip() if isinstance(item, str) else item for item in value]
        if not items:
            raise ConfigError(f"{key} needs at least one {what}, got an empty list")
    else:
        raise ConfigError(f"{key} must be a comma-separated list of {what}s, got {_show(value)}")
    if len(items) > max_len:
        raise ConfigError(f"{key} takes at most {max_len} {what}s, got {len(items)}")
    return items


def _distinct(items: Sequence[object], key: str) -> None:
    seen: set[object] = set()
    repeated = [item for item in items if item in seen or seen.add(item)]  # type: ignore[func-returns-value]
    if repeated:
        listing = ", ".join(str(item) for item in dict.fromkeys(repeated))
        raise ConfigError(f"{key} lists {listing} more than once; give each once")


def name_list(
    value: object, key: str, *, valid: Sequence[str] | None = None, what: str = "name"
) -> tuple[str, ...]:
    """Distinct names from ``"a,b,c"`` (or a sequence), each one of ``valid`` if given."""
    items = [text(item, key) for item in _items(value, key, MAX_LIST, what)]
    if valid is not None:
        unknown = [item for item in items if item not in valid]
        if unknown:
            raise ConfigError(f"unknown {what}(s) {', '.join(unknown)} in {key}; valid: {', '.join(valid)}")
    _distinct(items, key)
    return tuple(items)


def integer_list(
    value: object, key: str, *, low: int | None = 0, high: int | None = MAX_SEED, distinct: bool = True
) -> tuple[int, ...]:
    """Integers from ``"0,1,2"`` (or a sequence), each in ``[low, high]``, distinct by default."""
    items = tuple(integer(item, key, low=low, high=high) for item in _items(value, key, MAX_LIST, "integer"))
    if distinct:
        _distinct(items, key)
    return items


def numbers(
    value: object,
    key: str,
    *,
    n: int | None = None,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
) -> tuple[float, ...]:
    """A vector of finite numbers from ``"1,0.5"`` (or a sequence), with ``n`` entries if given,
    each in the range (as :func:`number`)."""
    items = _items(value, key, MAX_VECTOR, "number")
    if n is not None and len(items) != n:
        raise ConfigError(
            f"{key} must have {n} entr{'y' if n == 1 else 'ies'}, got {len(items)}: {_show(value)}"
        )
    bounds = {"low": low, "high": high, "low_open": low_open, "high_open": high_open, "unit": unit}
    return tuple(number(item, key, **bounds) for item in items)  # type: ignore[arg-type]


def pole_text(pole: complex) -> str:
    """A pole as :func:`poles` reads it back exactly: ``-2.0`` for a real one, ``-2.0+3.5j`` for a
    complex one (the shortest digits that round-trip, for each part)."""
    pole = complex(pole)
    if pole.imag == 0:
        return repr(pole.real)
    return f"{pole.real!r}{pole.imag:+}j"


def _shown_pole(pole: complex) -> str:
    return f"{pole.real:g}{pole.imag:+g}j"


def _complex(item: object, key: str) -> complex | None:
    """``item`` as a complex number where it is a number or a complex one's text, else ``None`` (the
    text of a real number, or something :func:`number` refuses)."""
    if isinstance(item, str):
        try:
            float(item)
            return None
        except ValueError:
            pass
        try:
            parsed = complex(item) if "j" in item.lower() else None
        except ValueError:
            parsed = None
        if parsed is None:
            raise ConfigError(
                f"{key} takes real numbers and complex ones written a+bj, in conjugate pairs (e.g. -2 or "
                f"-2+3j,-2-3j), got {_show(item)}"
            )
    elif isinstance(item, Complex) and not isinstance(item, bool):
        parsed = complex(item)
    else:
        return None
    return parsed


def poles(
    value: object,
    key: str,
    *,
    high: float | None = None,
    high_open: bool = False,
    unit: str = "",
) -> tuple[complex, ...]:
    """Poles (roots of a polynomial with real coefficients) from ``"-1,-2+3j,-2-3j"`` (or a sequence).

    A real pole is a number (returned as a float, checked as :func:`number`); a complex one is written
    ``a+bj`` or ``a-bj`` (Python's syntax, without spaces), is returned as a complex, and must come
    with its conjugate, as often as it appears. Every real part is at most ``high`` (below it if
    ``high_open``). Returned in the given order.
    """
    parsed: list[complex] = []
    for item in _items(value, key, MAX_VECTOR, "pole"):
        pole = _complex(item, key)
        if pole is None or pole.imag == 0:
            real = item if pole is None else pole.real
            parsed.append(number(real, key, high=high, high_open=high_open, unit=unit))
            continue
        if not (math.isfinite(pole.real) and math.isfinite(pole.imag)):
            raise ConfigError(f"{key} must be finite, got {_show(item) if isinstance(item, str) else pole}")
        if not _in_range(pole.real, None, high, False, high_open):
            expected = _range_text(None, high, False, high_open, unit)
            shown = _show(item) if isinstance(item, str) else _shown_pole(pole)
            raise ConfigError(f"{key} must have real parts{expected}, got {shown}")
        parsed.append(pole)
    complex_ones = [p for p in parsed if isinstance(p, complex)]
    for pole in dict.fromkeys(complex_ones):
        conjugate = pole.conjugate()
        if complex_ones.count(conjugate) != complex_ones.count(pole):
            raise ConfigError(
                f"{key} has {_shown_pole(pole)} without its conjugate {_shown_pole(conjugate)}: complex "
                f"poles come in conjugate pairs (a real plant's closed loop has real coefficients); give "
                f"both, e.g. {key}={_shown_pole(pole)},{_shown_pole(conjugate)}"
            )
    return tuple(parsed)
