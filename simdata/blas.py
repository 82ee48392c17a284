"""The BLAS kernels a dataset is computed with, pinned, so that the same seed gives the same bytes on any x86 CPU.

numpy's OpenBLAS picks its kernels by CPU (SkylakeX on AVX-512, Haswell on AVX2 and AMD Zen), and they round
differently. highway-env's vehicle dynamics and lane geometry run through them (`np.dot` of 2-vectors,
`np.linalg.norm`, `R @ p`), so the simulation itself drifted by 1e-15 m between CPUs and, unpinned, `small` had
the digest e812769b… on AVX-512 machines and 3ff6203e… on AVX2 ones (Nehalem's kernels gave a third). OpenBLAS
reads OPENBLAS_CORETYPE once, when it loads, so the generator simulates in worker processes started with it
(simdata.generate) and the nuScenes export runs in one (call_pinned); a process whose OpenBLAS runs the pinned
kernels already computes in-process.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import platform
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

PINNED_CORE = "Haswell"  # what AVX2 and Zen CPUs run unpinned, so their datasets keep their digests
MAIN_GUARD = '{caller} starts worker processes, so a script that calls it must do so under `if __name__ == "__main__":`'
R = TypeVar("R")


def blas_core() -> str | None:
    """The core type this process's OpenBLAS (the one numpy's wheel ships) runs, e.g. "SkylakeX"; None where
    numpy links another BLAS or the library cannot be asked."""
    import numpy as np

    libs = Path(np.__file__).parent.with_name("numpy.libs")  # where the Linux wheels keep it (numpy 2 and 1)
    for lib in sorted(libs.glob("lib*openblas*.so*")) if libs.is_dir() else []:
        try:
            loaded = ctypes.CDLL(str(lib))  # the library numpy has loaded already: the same handle
        except OSError:
            continue
        for symbol in ("scipy_openblas_get_corename64_", "openblas_get_corename64_", "openblas_get_corename"):
            ask = getattr(loaded, symbol, None)
            if ask is not None:
                ask.restype = ctypes.c_char_p
                name = ask()
                return name.decode() if name else None
    return None


def pinnable() -> bool:
    """Whether the pin applies here: a CPU that runs Haswell's kernels whose numpy runs the OpenBLAS it ships (the
    Linux wheels' numpy.libs, the only place blas_core looks)."""
    return _runs_haswell_kernels() and blas_core() is not None


def _runs_haswell_kernels() -> bool:
    """Linux x86 with AVX2 and FMA, read from /proc/cpuinfo (so without numpy): OpenBLAS takes a forced core type
    without checking, and Haswell's kernels elsewhere would be illegal instructions."""
    return {"avx2", "fma"} <= _linux_cpu_flags()


def generation_core() -> str:
    """The core the generator's simulation and rendering run with here (what the manifest records)."""
    return PINNED_CORE if pinnable() else (blas_core() or "unknown")


def pin_before_numpy() -> None:
    """Pin this process's own OpenBLAS, for a process that generates in-process and has not loaded numpy yet: the
    test suite (tests/conftest.py), whose fault-injection tests patch the generator in-process and must make the
    bytes that spawned workers make. A no-op where the pin does not apply (no AVX2 and FMA, or not Linux x86)."""
    if not _runs_haswell_kernels() or os.environ.get("OPENBLAS_CORETYPE") == PINNED_CORE:
        return
    if "numpy" in sys.modules:
        raise RuntimeError("simdata.blas.pin_before_numpy: numpy is loaded already, so its OpenBLAS keeps the kernels "
                           f"it picked; set OPENBLAS_CORETYPE={PINNED_CORE} before anything imports numpy")  # fmt: skip
    os.environ["OPENBLAS_CORETYPE"] = PINNED_CORE


def _linux_cpu_flags() -> set[str]:
    if platform.system() != "Linux" or platform.machine().lower() not in ("x86_64", "amd64"):
        return set()
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    return set(line.partition(":")[2].split())


@contextmanager
def pinned_environment() -> Iterator[None]:
    """OPENBLAS_CORETYPE set to the pinned core while worker processes are started (they inherit the
    environment; this process's own OpenBLAS has loaded already and keeps its kernels)."""
    before = os.environ.get("OPENBLAS_CORETYPE")
    os.environ["OPENBLAS_CORETYPE"] = PINNED_CORE
    try:
        yield
    finally:
        if before is None:
            del os.environ["OPENBLAS_CORETYPE"]
        else:
            os.environ["OPENBLAS_CORETYPE"] = before


def must_spawn(caller: str) -> bool:
    """Whether pinned work must run in spawned processes here: the pin applies and this process's OpenBLAS runs
    other kernels. Refused in a spawned worker that is still importing its parent's main script: a script that
    calls `caller` without a main guard would otherwise run it again, whole, in each worker."""
    if getattr(mp.current_process(), "_inheriting", False):  # what multiprocessing itself checks (spawn.py)
        raise RuntimeError(MAIN_GUARD.format(caller=caller))
    return pinnable() and blas_core() != PINNED_CORE


@contextmanager
def pinned_pool(workers: int, caller: str) -> Iterator[ProcessPoolExecutor]:
    """`workers` spawned processes whose OpenBLAS loads pinned (a fresh interpreter also shares no torch/OpenMP
    state with this one); a worker that dies is a one-line error naming the likeliest cause."""
    with pinned_environment(), ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        try:
            yield pool
        except BrokenProcessPool as e:
            raise RuntimeError(f"a worker process of {caller} died; " + MAIN_GUARD.format(caller=caller)) from e


def call_pinned(caller: str, fn: Callable[..., R], *args: Any, **kwargs: Any) -> R:
    """fn(*args, **kwargs) computed with the pinned kernels: here where this process runs them already (or none can
    be pinned), else in one spawned process (fn, its arguments, result and exceptions must pickle)."""
    if not must_spawn(caller):
        return fn(*args, **kwargs)
    with pinned_pool(1, caller) as pool:
        return pool.submit(fn, *args, **kwargs).result()
