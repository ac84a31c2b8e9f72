"""Reading validated values out of TOML tables, with the key path in every error.

A :class:`Table` wraps one table of a scenario file. Each getter checks one key
and remembers it; :meth:`Table.finish` then refuses every key nobody asked for,
so a typo is an error, never a silently ignored setting.
"""

from __future__ import annotations

import copy
import difflib
import math
from collections.abc import Mapping
from numbers import Integral, Real
from typing import Any

import numpy as np

from .errors import InputError

__all__ = ["Table", "MISSING", "as_array", "plain"]

MISSING = object()
"""Default meaning "this key is required"."""


def _is_number(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


class Table:
    """One table of a scenario file.

    Parameters
    ----------
    data : Mapping
        The parsed TOML table.
    path : str
        Dotted key path of the table itself ("" for the top level).
    file : str, optional
        File name for error messages.
    """

    def __init__(self, data: Any, path: str = "", file: str | None = None):
        if not isinstance(data, Mapping):
            raise InputError(f"must be a table, got {data!r}", file=file, key=path or None)
        self.data = data
        self.path = path
        self.file = file
        self._seen: set[str] = set()

    # -- plumbing --------------------------------------------------------------
    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str | None, message: str) -> InputError:
        return InputError(message, file=self.file, key=self.key(name) if name else self.path or None)

    def __contains__(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = MISSING) -> Any:
        self._seen.add(name)
        if name not in self.data:
            if default is MISSING:
                raise self.error(name, "is required")
            return default
        return self.data[name]

    def _missing(self, name: str, default: Any) -> bool:
        """True when ``name`` is absent and ``default`` should be used."""
        self._seen.add(name)
        if name in self.data:
            return False
        if default is MISSING:
            raise self.error(name, "is required")
        return True

    def sub(self, name: str, default: Any = MISSING) -> "Table":
        """The sub-table ``name`` (an empty one if absent and ``default`` is ``{}``)."""
        return Table(self.raw(name, default), self.key(name), self.file)

    def names(self) -> list[str]:
        """Keys of this table (for tables keyed by user-chosen names)."""
        return list(self.data)

    def finish(self, hint: str = "", known: tuple[str, ...] = ()) -> None:
        """Refuse every key that no getter asked for.

        ``known`` names the keys valid here that no getter asked for because they
        are optional and absent; the message lists them with the others and
        proposes the closest one to a misspelt key.
        """
        unknown = [k for k in self.data if k not in self._seen]
        if unknown:
            keys = sorted(self._seen | set(known))
            close = difflib.get_close_matches(str(unknown[0]), keys, n=1, cutoff=0.6)
            guess = f"did you mean {close[0]!r}? " if close else ""
            raise self.error(
                unknown[0], f"unknown key{(' ' + hint) if hint else ''}; {guess}known keys here: "
                            f"{', '.join(keys) or 'none'}"
            )

    # -- getters ---------------------------------------------------------------
    def number(self, name: str, default: Any = MISSING, *, unit: str = "", minimum: float | None = None,
               positive: bool = False, maximum: float | None = None) -> float:
        if self._missing(name, default):
            return default
        value = self.data[name]
        unit_text = f" ({unit})" if unit else ""
        if not _is_number(value):
            raise self.error(name, f"must be a number{unit_text}, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(name, f"must be finite{unit_text}, got {value!r}")
        if positive and value <= 0:
            raise self.error(name, f"must be > 0{unit_text}, got {value:g}")
        if minimum is not None and value < minimum:
            raise self.error(name, f"must be >= {minimum:g}{unit_text}, got {value:g}")
        if maximum is not None and value > maximum:
            raise self.error(name, f"must be <= {maximum:g}{unit_text}, got {value:g}")
        return value

    def integer(self, name: str, default: Any = MISSING, *, minimum: int | None = None) -> int:
        if self._missing(name, default):
            return default
        value = self.data[name]
        if isinstance(value, bool) or not isinstance(value, Integral):
            raise self.error(name, f"must be a whole number, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(name, f"must be >= {minimum}, got {value}")
        return int(value)

    def string(self, name: str, default: Any = MISSING) -> str:
        if self._missing(name, default):
            return default
        value = self.data[name]
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {value!r}")
        return value

    def boolean(self, name: str, default: Any = MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false, got {value!r}")
        return value

    def choice(self, name: str, choices: tuple[str, ...], default: Any = MISSING) -> str:
        value = self.raw(name, default)
        if value not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def vector(self, name: str, size: int, default: Any = MISSING, *, unit: str = "",
               labels: str = "", minimum: float | None = None,
               scalar: bool = False) -> tuple[float, ...]:
        """A list of exactly ``size`` finite numbers, as a tuple of floats.

        For short fixed-length vectors such as a velocity [north, east, down], m/s.
        ``labels`` names the components in messages (e.g. "[north, east, down]");
        ``minimum`` bounds every component from below; with ``scalar`` a single number
        is accepted too and stands for every component. ``default`` is returned as is.
        """
        unit_text = f" ({unit})" if unit else ""
        expected = f"a list of {size} finite numbers{' ' + labels if labels else ''}{unit_text}"
        if scalar:
            expected = f"a number or {expected}"
        self._seen.add(name)
        if name not in self.data:
            if default is MISSING:
                raise self.error(name, f"is missing; expected {expected}")
            return default
        value = self.data[name]
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if scalar and _is_number(value):
            value = [value] * size
        if not isinstance(value, (list, tuple)):
            raise self.error(name, f"must be {expected}, got {value!r}")
        if len(value) != size:
            raise self.error(name, f"must be {expected}, got {len(value)} items")
        if not all(_is_number(v) and math.isfinite(v) for v in value):
            raise self.error(name, f"must be {expected}, got {value!r}")
        if minimum is not None and any(v < minimum for v in value):
            raise self.error(name, f"every component must be >= {minimum:g}{unit_text}, "
                                   f"got {self.data[name]!r}")
        return tuple(float(v) for v in value)

    def array(self, name: str, default: Any = MISSING, *, shape: tuple[int | None, ...] | None = None,
              unit: str = "") -> np.ndarray:
        """A list (or list of lists) of finite numbers, checked against ``shape``.

        ``None`` in ``shape`` accepts any length along that axis.
        """
        if self._missing(name, default):
            return default
        value = self.data[name]
        return as_array(value, shape, lambda msg: self.error(name, msg), unit)


def as_array(value: Any, shape, fail, unit: str = "") -> np.ndarray:
    """``value`` as a float array of ``shape``; ``fail(message)`` builds the error."""
    unit_text = f" ({unit})" if unit else ""
    want = "x".join("n" if s is None else str(s) for s in shape) if shape else ""

    def bad(detail: str):
        expected = f"a {want} array of numbers" if shape and len(shape) > 1 else (
            f"a list of {want} numbers" if shape else "numbers")
        return fail(f"must be {expected}{unit_text}; {detail}")

    def check(v):
        if isinstance(v, (list, tuple)):
            for item in v:
                check(item)
        elif not _is_number(v):
            raise bad(f"got {v!r}")

    check(value)
    try:
        arr = np.asarray(value, dtype=float)
    except ValueError:
        raise bad("rows have different lengths") from None
    if shape is not None:
        if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
            raise bad(f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise bad("got a non-finite value")
    return arr


def plain(value: Any) -> Any:
    """A copy of ``value`` as TOML data holds it: tables as dicts with string keys, tuples
    as lists, numpy arrays and numbers as Python lists and numbers."""
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if hasattr(value, "tolist"):
        return value.tolist()
    return copy.deepcopy(value)
