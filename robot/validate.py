"""Input checks shared by every layer: config fields, command-line numbers, real arrays.

Every input is refused before work starts, with one line naming what is wrong:

* :func:`check_fields` checks each field of a (frozen) dataclass config against its declared
  type: ``int`` fields hold integers (not ``True``, not ``1.5``), ``float`` fields finite real
  numbers (never NaN, inf or complex), ``bool`` fields booleans, ``str`` fields text, tuples
  element by element. Config classes call it first in ``__post_init__``, then check ranges, so
  a range check (``v <= 0``) never sees a NaN that would slip through it.
* argparse types (:func:`positive_int`, :func:`positive_float`, :func:`image_size`, ...) refuse
  ``nan``, ``inf``, negative counts and malformed sizes on the command line.
* :func:`real_array` turns a value into a finite real float64 array or refuses it (a complex
  number would otherwise lose its imaginary part silently).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import numbers
import re
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

IMAGE_SIDE = (8, 4096)  # the smallest and largest camera image side accepted anywhere


def _kind_of(annotation: Any) -> tuple[str, bool]:
    """(the declared type without ``None``, whether ``None`` is allowed) of a dataclass field."""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    text = text.replace(" ", "")
    optional = False
    m = re.fullmatch(r"(?:typing\.)?Optional\[(.*)\]", text)
    if m:
        text, optional = m.group(1), True
    parts = [p for p in _split_top(text, "|")]
    if "None" in parts:
        optional = True
        parts = [p for p in parts if p != "None"]
    return ("|".join(parts), optional)


def _split_top(text: str, sep: str) -> list[str]:
    """Split ``text`` at ``sep`` outside brackets."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += ch == "["
        depth -= ch == "]"
        if ch == sep and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return out


def _problem(kind: str, value: Any) -> str | None:
    """Why ``value`` is not of ``kind`` (None when it is, or when the kind is not checked here)."""
    if kind == "int":
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            return "must be an integer"
        return None
    if kind == "float":
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            return "must be a real number"
        if not math.isfinite(float(value)):
            return "must be finite"
        return None
    if kind == "bool":
        return None if isinstance(value, (bool, np.bool_)) else "must be true or false"
    if kind == "str":
        return None if isinstance(value, str) else "must be text"
    m = re.fullmatch(r"tuple\[(.*)\]", kind)
    if m:
        if not isinstance(value, (tuple, list)):
            return "must be a list"
        items = _split_top(m.group(1), ",")
        if len(items) == 2 and items[1] == "...":
            items = [items[0]] * len(value)
        elif len(items) != len(value):
            return f"must have {len(items)} entries"
        for i, (k, v) in enumerate(zip(items, value)):
            why = _problem(k, v)
            if why is not None:
                return f"entry {i} {why} (got {v!r})"
    return None


def check_fields(obj: Any, where: str | None = None) -> None:
    """Raise ``ValueError`` unless every field of dataclass ``obj`` holds a value of its declared type.

    Checked kinds: ``int``, ``float`` (finite, real), ``bool``, ``str`` and tuples of them, each
    optionally ``| None``; other annotations are left to the class's own checks. The message
    names the field: ``TrainConfig.lr must be finite, got nan``.
    """
    prefix = where if where is not None else type(obj).__name__
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        kind, optional = _kind_of(f.type)
        if value is None:
            if not optional and kind in ("int", "float", "bool"):
                raise ValueError(f"{prefix}.{f.name} must be given, got None")
            continue
        why = _problem(kind, value)
        if why is not None:
            raise ValueError(f"{prefix}.{f.name} {why}, got {value!r}")


def require(condition: bool, message: str) -> None:
    """``ValueError(message)`` unless ``condition``."""
    if not condition:
        raise ValueError(message)


def real_array(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` as a finite real float64 array (of ``shape`` if given), or ``ValueError``.

    Complex, boolean, text and object values are refused rather than converted.
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} is not numeric ({exc})") from None
    if raw.dtype.kind not in "iuf":
        what = "complex" if raw.dtype.kind == "c" else f"{raw.dtype} values"
        raise ValueError(f"{name} must hold real numbers, got {what}: {value!r}")
    arr = raw.astype(np.float64)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def finite_number(name: str, value: Any, positive: bool = False, minimum: float | None = None) -> float:
    """``value`` as a finite real float (``> 0`` with ``positive``; ``>= minimum``), or ``ValueError``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise ValueError(f"{name} must be a finite real number, got {value!r}")
    v = float(value)
    if positive and v <= 0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    if minimum is not None and v < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {value!r}")
    return v


# ---- argparse types ---------------------------------------------------------------------------

def _number_type(kind: type, what: str, ok: Callable[[float], bool]) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if not (math.isfinite(value) and ok(value)):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    parse.__name__ = what
    return parse


positive_int = _number_type(int, "a positive integer", lambda v: v > 0)
nonneg_int = _number_type(int, "an integer >= 0", lambda v: v >= 0)
positive_float = _number_type(float, "a positive finite number", lambda v: v > 0)
nonneg_float = _number_type(float, "a finite number >= 0", lambda v: v >= 0)
finite_float = _number_type(float, "a finite number", lambda v: True)
fraction = _number_type(float, "a number in [0, 1]", lambda v: 0 <= v <= 1)


def int_range(lo: int, hi: int) -> Callable[[str], int]:
    """argparse type of an integer in ``[lo, hi]`` (``--crf``: ``int_range(0, 51)``)."""
    return _number_type(int, f"an integer in [{lo}, {hi}]", lambda v: lo <= v <= hi)


MAX_TIMEOUT_S = 3600.0  # the longest episode timeout (sim seconds) any command accepts
MAX_DURATION_S = 86_400.0  # the longest run of the arm (hardware.deploy/teleop --seconds): one day

timeout_s = _number_type(float, f"a number of seconds in (0, {MAX_TIMEOUT_S:g}]", lambda v: 0 < v <= MAX_TIMEOUT_S)
seconds_or_zero = _number_type(float, f"a number of seconds in [0, {MAX_TIMEOUT_S:g}]",
                               lambda v: 0 <= v <= MAX_TIMEOUT_S)  # --follow-through
duration_s = _number_type(float, f"a number of seconds in (0, {MAX_DURATION_S:g}]", lambda v: 0 < v <= MAX_DURATION_S)


def check_timeout(value: Any, what: str = "timeout_s") -> float:
    """An episode timeout given in code as a finite number of seconds in (0, MAX_TIMEOUT_S], or ``ValueError``
    (``1e30`` would let a stuck episode run for ever)."""
    v = finite_number(what, value, positive=True)
    if v > MAX_TIMEOUT_S:
        raise ValueError(f"{what} must be at most {MAX_TIMEOUT_S:g} s, got {value!r}")
    return v


image_side = _number_type(int, f"an image side in [{IMAGE_SIDE[0]}, {IMAGE_SIDE[1]}] pixels",
                          lambda v: IMAGE_SIDE[0] <= v <= IMAGE_SIDE[1])


def parse_image_size(text: str) -> tuple[int, int]:
    """``"128x96"`` -> ``(128, 96)``; ``ValueError`` unless both sides are integers in [8, 4096]."""
    parts = str(text).lower().split("x")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise ValueError(f"image size must look like 128x96 (WxH), got {text!r}") from None
    lo, hi = IMAGE_SIDE
    if not (lo <= w <= hi and lo <= h <= hi):
        raise ValueError(f"image size sides must lie in [{lo}, {hi}], got {text!r}")
    return w, h


def check_image_size(value: Any, what: str = "image_size") -> tuple[int, int]:
    """A ``(width, height)`` pair given in code as two integers in [8, 4096], or ``ValueError``
    (``(64.9, 48.2)`` is refused, not cut to 64x48)."""
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise ValueError(f"{what} must be a (width, height) pair, got {value!r}")
    lo, hi = IMAGE_SIDE
    for v in value:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral) or not lo <= int(v) <= hi:
            raise ValueError(f"{what} must be two integers in [{lo}, {hi}], got {value!r}")
    return int(value[0]), int(value[1])


def image_size(text: str) -> tuple[int, int]:
    """argparse type of ``--image-size WxH`` (see :func:`parse_image_size`)."""
    try:
        return parse_image_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


image_size.__name__ = "WxH"


# ---- list options: one rule everywhere --------------------------------------------------------------------------

def check_unique(items: Iterable[Any], what: str, key: Callable[[Any], Any] | None = None) -> None:
    """``ValueError`` naming ``what`` and the first item given twice (``key``: what makes two items the same)."""
    seen: set[Any] = set()
    for item in items:
        k = key(item) if key is not None else item
        if k in seen:
            raise ValueError(f"{what}: {item!s} given twice (every list option refuses duplicates)")
        seen.add(k)


def split_names(text: Any, what: str) -> tuple[str, ...]:
    """A comma-separated list option (``--methods a,b``) as a tuple of its items.

    The one rule of every list option: an empty list, an empty item (``a,,b``, ``,``) or an item
    given twice is refused with one line naming the option; an empty list never means "everything".
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"{what}: an empty list (give at least one item)")
    items = tuple(t.strip() for t in text.split(","))
    if any(not t for t in items):
        raise ValueError(f"{what}: an empty item in {text!r}")
    check_unique(items, what)
    return items


def split_numbers(text: Any, what: str, item: Callable[[str], Any]) -> tuple[Any, ...]:
    """A comma-separated list of numbers (``--thresholds 0.2,0.3``), each through the typed parser
    ``item`` (:func:`fraction`, :func:`positive_int`, ...), under :func:`split_names`' rule."""
    values = []
    for name in split_names(text, what):
        try:
            values.append(item(name))
        except argparse.ArgumentTypeError as exc:
            raise ValueError(f"{what}: {exc}") from None
    check_unique(values, what)
    return tuple(values)


def parse_assignments(items: Iterable[str], what: str = "--set",
                      value: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """``["chunk=60", "lr=1e-4"]`` -> ``{"chunk": 60, "lr": 1e-4}`` (``value`` parses each text).

    The list rule for ``FIELD=VALUE`` options: an item without ``=`` or without a field, and a field
    given twice (``--set lr=1e-3 --set lr=1e-2``, which would keep the last silently), are refused
    naming the option.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"{what} expects FIELD=VALUE, got {item!r}")
        if key in out:
            raise ValueError(f"{what}: the field {key} given twice (every list option refuses duplicates)")
        out[key] = value(text) if value is not None else text
    return out
