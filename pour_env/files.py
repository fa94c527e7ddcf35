"""Atomic output: every file is written beside its target and renamed over it, so a crash
never leaves a half-written file in place of a good one. The temporary file is hidden and named after
its target and its writer's process id (``.NAME.PID.XXXX.tmp``): a killed writer's leftovers are removed
by the next write of the same target (:func:`remove_stale`), a live writer's never are. JSON is strict:
NaN and inf are written as ``null``."""

from __future__ import annotations

import glob
import json
import math
import os
import pathlib
import shutil
import tempfile
from collections.abc import Callable
from typing import Any


def atomic_write(path: str | os.PathLike, write: Callable[[str], Any]) -> pathlib.Path:
    """Call ``write(tmp_path)``, then rename tmp_path over ``path`` (same folder, same file system)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(path.parent, f".{glob.escape(path.name)}.*.tmp")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the permissions open() would
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def not_a_folder(folder: str | os.PathLike) -> pathlib.Path | None:
    """The first of ``folder`` and its parents that exists and is not a folder (a file or a broken symbolic link in
    the way of writing into ``folder``), or None."""
    for p in (pathlib.Path(folder), *pathlib.Path(folder).parents):
        if p.exists() or p.is_symlink():
            return None if p.is_dir() else p
    return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale(folder: str | os.PathLike, pattern: str = "**/.*.tmp") -> list[pathlib.Path]:
    """Remove the temporary files (or folders) under ``folder`` matching ``pattern`` whose writer (the process
    id in their name, ``.NAME.PID.XXXX.tmp``) is no longer running; returns them. Others are left alone."""
    removed = []
    for p in pathlib.Path(folder).glob(pattern):
        parts = p.name.rsplit(".", 3)  # [.NAME, PID, XXXX, tmp]
        if len(parts) == 4 and parts[1].isdigit() and not _alive(int(parts[1])):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
            removed.append(p)
    return removed


def write_text(path, text: str) -> pathlib.Path:
    def w(tmp):
        with open(tmp, "w") as f:
            f.write(text)

    return atomic_write(path, w)


def strict(data: Any) -> Any:
    """``data`` with every non-finite float (NaN, inf) replaced by None, so that it is strict JSON."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: strict(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [strict(v) for v in data]
    return data


def write_json(path, data: Any) -> pathlib.Path:
    """``data`` as strict JSON (:func:`strict`: NaN and inf become null)."""
    return write_text(path, json.dumps(strict(data), indent=2, sort_keys=False, allow_nan=False) + "\n")


def save_figure(fig, path, **kwargs) -> pathlib.Path:
    """matplotlib ``fig.savefig`` through :func:`atomic_write` (format from the target's suffix)."""
    fmt = pathlib.Path(path).suffix.lstrip(".") or "png"
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format=fmt, **kwargs))
