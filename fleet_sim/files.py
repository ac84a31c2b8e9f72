"""The files the commands read and write.

Input: TOML files read defensively, so that whatever a file holds (binary data,
UTF-16 text, arrays nested a thousand deep) ends in one :class:`InputError` naming
the file, never in a traceback. Output: folders and files checked for writability
before any simulation starts, and scenario names turned into safe folder names.
"""

from __future__ import annotations

import os
import re
import tomllib
import uuid
from pathlib import Path
from typing import Any

from .errors import InputError

__all__ = ["MAX_DEPTH", "MAX_FILE_BYTES", "check_out_dir", "check_out_file", "default_out", "read_toml",
           "slug"]

MAX_FILE_BYTES = 64 * 2 ** 20
"""Largest input file read (bytes): per-drone initial states of 100,000 drones fit."""
MAX_DEPTH = 16
"""Deepest nesting of tables and arrays in an input file (a scenario needs 4)."""


# ----------------------------------------------------------------------------
# Input
# ----------------------------------------------------------------------------
def read_toml(path: str | Path) -> dict:
    """Parse a TOML file; anything wrong with it is an :class:`InputError` naming it."""
    path = Path(path)
    text = _read_text(path)
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError) as exc:  # ValueError: an integer of thousands of digits
        raise InputError(f"not valid TOML: {exc}", file=str(path)) from None
    except RecursionError:
        raise InputError(f"not readable: arrays or tables nested deeper than {MAX_DEPTH}", file=str(path)) from None
    _check_depth(data, str(path))
    return data


def _read_text(path: Path) -> str:
    """The text of ``path``, decoded as UTF-8 (a UTF-8 byte-order mark is dropped)."""
    file = str(path)
    try:
        if path.is_dir():
            raise InputError("is a directory, not a TOML file", file=file)
        if not path.exists():
            raise InputError("no such file", file=file)
        if not path.is_file():
            raise InputError("is not a regular file", file=file)
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise InputError(f"is {size / 2 ** 20:.0f} MiB, more than an input file may be "
                             f"({MAX_FILE_BYTES // 2 ** 20} MiB)", file=file)
        raw = path.read_bytes()
    except PermissionError:
        raise InputError("cannot be read: permission denied", file=file) from None
    except OSError as exc:
        raise InputError(f"cannot be read: {exc.strerror or exc}", file=file) from None
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise InputError("is UTF-16 text; TOML files are UTF-8: save it as UTF-8", file=file)
    if b"\x00" in raw:
        raise InputError("is a binary file, not TOML text", file=file)
    try:
        return raw.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        raise InputError(f"is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); TOML files "
                         "are UTF-8", file=file) from None


def _check_depth(data: Any, file: str) -> None:
    """Refuse tables and arrays nested deeper than :data:`MAX_DEPTH`, and integers beyond
    the 64 bits TOML allows, naming the key."""
    stack = [(data, "", 0)]
    while stack:
        node, key, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise InputError(f"tables or arrays nested deeper than {MAX_DEPTH}", file=file, key=key or None)
        if isinstance(node, int) and not isinstance(node, bool) and not -2 ** 63 <= node < 2 ** 63:
            raise InputError(f"an integer of {node.bit_length()} bits is beyond the 64-bit range of TOML "
                             "integers", file=file, key=key or None)
        if isinstance(node, dict):
            stack.extend((v, f"{key}.{k}" if key else str(k), depth + 1) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((v, key, depth + 1) for v in node)


# ----------------------------------------------------------------------------
# Output
# ----------------------------------------------------------------------------
def slug(name: str) -> str:
    """``name`` as a safe folder name: letters, digits, ``.``, ``_`` and ``-`` only,
    no leading dot, at most 80 characters (``"scenario"`` if nothing is left).

    ``"../../x"`` gives ``"x"``, ``"/etc/fleet"`` gives ``"etc-fleet"``.
    """
    text = re.sub(r"[^A-Za-z0-9._-]+", "-", str(name)).strip(".-")
    text = re.sub(r"\.{2,}", ".", text)[:80].strip(".-")
    return text or "scenario"


def default_out(name: str, suffix: str = "") -> Path:
    """The default output folder of a scenario called ``name``: ``out/SLUG[suffix]``."""
    return Path("out") / f"{slug(name)}{suffix}"


def check_out_dir(path: str | Path, key: str = "--out") -> Path:
    """Make sure the folder ``path`` exists and takes files, before anything runs.

    Creates it (with its parents) and writes and removes a probe file.

    Raises
    ------
    InputError
        On ``key``, saying why the folder cannot be written.
    """
    if not str(path).strip():
        raise InputError("must name a folder, got an empty string", key=key)
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".fleet-sim-probe-{uuid.uuid4().hex}"
        probe.write_bytes(b"")
        probe.unlink()
    except FileExistsError:
        raise InputError(f"{path} is a file, not a folder", key=key) from None
    except OSError as exc:
        raise InputError(f"cannot write into {path}: {exc.strerror or exc}", key=key) from None
    return path


def check_out_file(path: str | Path, key: str) -> Path:
    """Make sure the file ``path`` can be written, without creating it.

    Its folder must exist and be writable; an existing ``path`` must be a file.

    Raises
    ------
    InputError
        On ``key``, saying why.
    """
    if not str(path).strip():
        raise InputError("must name a file, got an empty string", key=key)
    path = Path(path)
    parent = path.parent
    if path.is_dir():
        raise InputError(f"{path} is a folder, not a file", key=key)
    if not parent.is_dir():
        raise InputError(f"no folder {parent} to write {path.name} into", key=key)
    probe = parent / f".fleet-sim-probe-{uuid.uuid4().hex}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
        if path.exists() and not os.access(path, os.W_OK):
            raise PermissionError(13, "permission denied")
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}", key=key) from None
    return path
