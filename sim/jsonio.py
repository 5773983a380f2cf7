"""Versioned JSON files: atomic writes and format checks shared by every file we write."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from sim.errors import TrussError


class FileFormatError(TrussError, ValueError):
    """A file is malformed; the message names the file and the broken part."""


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` through a temp file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; give the file normal permissions
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_json(path: str | os.PathLike, obj: Any, indent: int | None = 1) -> None:
    """Write `obj` as JSON atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=indent) + "\n").encode())


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file, turning syntax errors into a FileFormatError naming line and column."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FileFormatError(f"{path}: file not found") from None
    except OSError as e:
        raise FileFormatError(f"{path}: cannot read: {e.strerror}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise FileFormatError(
            f"{path}: not valid JSON: {e.msg} at line {e.lineno} column {e.colno}"
        ) from None


def check_format(obj: Any, expected: str, where: str) -> None:
    """Refuse a document whose `format` field is missing or not the version we read."""
    if not isinstance(obj, dict):
        raise FileFormatError(f"{where}: expected a JSON object at the top level")
    found = obj.get("format")
    if found is None:
        raise FileFormatError(f"{where}: missing 'format' field (expected {expected!r})")
    if found != expected:
        kind = expected.split("/")[0]
        if isinstance(found, str) and found.split("/")[0] == kind:
            raise FileFormatError(
                f"{where}: unsupported version {found!r} (this tool reads {expected!r})"
            )
        raise FileFormatError(f"{where}: format is {found!r}, expected {expected!r}")


def canonical_hash(obj: Any) -> str:
    """Short stable hash of a JSON-able object (sorted keys, no whitespace)."""
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
