"""Crash-safe writes: a file or a directory appears whole or not at all.

The new content is written under a temporary name beside its destination (``.tmp-<name>``),
flushed to disk and renamed into place (``os.replace`` is atomic on POSIX), then the directory
entry is flushed, so a crash at any moment leaves either the old or the new version, never a
partial one.
"""
from __future__ import annotations

import os
import pathlib
import shutil
from typing import BinaryIO, Callable


def fsync_dir(path: pathlib.Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: str | pathlib.Path, write: Callable[[BinaryIO], object]) -> None:
    """Call ``write(file)`` on ``<dir>/.tmp-<name>``, fsync it, then rename it to ``path``."""
    path = pathlib.Path(path)
    tmp = path.with_name(f".tmp-{path.name}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    fsync_dir(path.parent)


def replace_directory(directory: str | pathlib.Path, fill: Callable[[pathlib.Path], object]) -> pathlib.Path:
    """Call ``fill(tmp_dir)`` on a fresh ``<dir>.tmp-<pid>``, then swap it in for ``directory``
    (a directory cannot be renamed over another: the old one is moved aside first, for the
    instant between the two renames, and removed after)."""
    directory = pathlib.Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = directory.with_name(f"{directory.name}.tmp-{os.getpid()}")
    old = directory.with_name(f"{directory.name}.old-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        fill(tmp)
        for entry in tmp.iterdir():
            if entry.is_file():
                with open(entry, "rb") as f:
                    os.fsync(f.fileno())
        if directory.exists():
            directory.rename(old)
        tmp.rename(directory)
        fsync_dir(directory.parent)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
    return directory
