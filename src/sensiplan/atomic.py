"""Atomic file writes: results appear whole or not at all (long jobs can be killed any time);
``to_jsonable``, the one conversion of results to JSON values."""

from __future__ import annotations

import math
import os
import sys
import tempfile
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

# The process umask, read once (os.umask can only be read by setting it).
_UMASK = os.umask(0)
os.umask(_UMASK)


@contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "wb", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary file beside ``path`` (``mode`` "wb" or "w", ``kwargs`` for ``open``); on
    a clean exit it is flushed and fsynced, replaces ``path`` in one ``os.replace``, and the
    folder is fsynced (so the new name survives a power cut too); on an exception it is
    removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    fsync_folder(path.parent)


def fsync_folder(folder: str | os.PathLike[str]) -> None:
    """fsync a folder (its entries: a rename or a new file in it); a no-op where the platform
    or file system cannot open or fsync folders."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save_figure_atomic(fig: Any, path: str | os.PathLike[str], **savefig_kwargs: Any) -> Path:
    """``fig.savefig`` into ``path`` atomically (format from the suffix)."""
    path = Path(path)
    with atomic_open(path) as handle, warnings.catch_warnings():
        # a character the font lacks (a scene name in CJK or an emoji) is left out of the
        # figure; matplotlib's warning about it would be the only noise on stderr
        warnings.filterwarnings("ignore", message="Glyph .* missing from", category=UserWarning)
        fig.savefig(handle, format=path.suffix.lstrip(".") or "png", **savefig_kwargs)
    return path


def to_jsonable(value: Any) -> Any:
    """Numpy and JAX values, paths and tuples as JSON values; a non-finite float as null (JSON
    has no NaN or infinity: null reads as "none", as in a failed plan's unset fields)."""
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    jax = sys.modules.get("jax")  # a JAX array only exists once jax is imported
    if isinstance(value, np.ndarray) or (jax is not None and isinstance(value, jax.Array)):
        return to_jsonable(np.asarray(value).tolist())
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if value is None or isinstance(value, str):
        return value
    return str(value)
