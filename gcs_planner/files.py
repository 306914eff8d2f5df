"""Atomic file writes: a temp file beside the target, fsync, rename. An interrupted write leaves no truncated file."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from gcs_planner.errors import FileFormatError, OutputError

T = TypeVar("T")


def write_text_atomic(path: Path, text: str) -> None:
    """Write `text` to `path` so that readers see the old file or the whole new one, never a part."""
    write_bytes_atomic(path, text.encode("utf-8"))


def ensure_dir(path: str | Path) -> Path:
    """mkdir -p `path`; OutputError naming it (e.g. --out /dev/null/x: not a directory) instead of an OSError."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{path}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path}: cannot create the directory: {exc.strerror or exc}") from None
    if not path.is_dir():
        raise OutputError(f"{path}: exists and is not a directory")
    return path


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Atomic write of `data`; OutputError naming the path when the OS refuses (no directory, disk full...)."""
    path = Path(path)
    ensure_dir(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: Path, obj: Any) -> None:
    """JSON with NaN refused (allow_nan=False): our files never carry NaN."""
    write_text_atomic(path, json.dumps(obj, indent=1, allow_nan=False) + "\n")


def read_json_file(path: str | Path, build: Callable[[Any], T]) -> T:
    """Read a JSON file and turn it into an object with `build`.

    Every failure is a FileFormatError that names the file: unreadable, not JSON (or nested too deep), or whatever
    `build` raises as FileFormatError (which names the field).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError, too deep / too long ints
        raise FileFormatError(f"{path}: not valid JSON: {exc}") from None
    try:
        return build(data)
    except FileFormatError as exc:
        raise FileFormatError(f"{path}: {exc}") from None
