"""One job per output folder: an OS file lock (`flock`) held for the length of `generate`, `merge` and `train`.

The kernel drops the lock when its holder exits, however it exits, so a killed job never leaves a stale lock;
the lock file itself is removed by its last holder, and a left-over one (from a kill) is only a name. The
shards of a job array (`generate --shard i/N`) share their folder: each holds it shared, plus its own shard
exclusively, so they run side by side while a whole-folder job (generate without --shard, merge) is refused.
"""

from __future__ import annotations

import errno
import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

LOCK_PREFIX = ".fiptr"
LOCK_SUFFIX = ".lock"
FOLDER_LOCK = f"{LOCK_PREFIX}{LOCK_SUFFIX}"
SETUP_LOCK = f"{LOCK_PREFIX}.setup{LOCK_SUFFIX}"  # held for a moment: the shards of a job array start at once


class FolderInUse(RuntimeError):
    """Another live process holds the folder's lock."""


def is_lock_file(name: str) -> bool:
    """The folder's own lock files, which do not make a folder "not empty"."""
    return name.startswith(LOCK_PREFIX) and name.endswith(LOCK_SUFFIX)


def shard_lock_name(index: int, count: int) -> str:
    return f"{LOCK_PREFIX}.shard-{index}-of-{count}{LOCK_SUFFIX}"


def lock_held(folder: Path, name: str = FOLDER_LOCK) -> bool:
    """Whether a live process holds `folder/name` exclusively (`generate`, `merge` or `train` under way there; the
    shards of a job array hold it shared, which this does not see). The file is not made; asking takes a shared
    lock for an instant, so a job that starts in the folder at that very instant is refused as if it were in use."""
    try:
        fd = os.open(Path(folder) / name, os.O_RDONLY)
    except (FileNotFoundError, NotADirectoryError):
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # which drops the shared lock taken to ask
    return False


@contextmanager
def folder_lock(folder: Path, *, shared: bool = False, name: str = FOLDER_LOCK, wait: bool = False) -> Iterator[None]:
    """Hold `folder/name` locked (exclusively, or shared with other shared holders) until the block ends; the
    folder is made if absent. Raises FolderInUse naming the folder and the holder's pid, or with `wait` waits."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "exists and is not a folder", str(folder))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise FolderInUse(f"{folder} is in use by another fiptr process (pid {holder})") from None
        # the last holder may have removed the file between our open and our lock: then lock the new one
        try:
            current = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            current = False
        if current:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        try:  # the last holder removes the file: an exclusive lock proves nobody else holds it
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            os.unlink(path)
        except OSError:
            pass
        os.close(fd)
