"""Compiled CFTOC QPs on disk, so that a native-path process need not import cvxpy.

The native fast path (:mod:`study.control.native`) compiles the CFTOC's QP and its parameter map
out of cvxpy once per distinct problem. Compiling is cheap (about 0.15 s); importing cvxpy is not
(about 1.1 s of a new process's start, most of a one-day ``study run``). A compiled problem is a
handful of dense arrays, a deterministic function of the problem's definition (the model's
matrices, the basal rate, the offsets and the problem settings) and of the code and library
versions that canonicalise it, so it is stored under a digest of exactly those
(:meth:`study.control.cftoc.CFTOC.definition_digest`) and read back bit for bit: a run that reads
it solves the same QP, to the last digit, as a run that compiled it (tested).

Where: the folder named by the environment variable ``STUDY_CACHE_DIR`` (empty: no disk cache);
otherwise, when the package runs from a source checkout (the suite's own set-up installs it so),
the checkout's ``build/cache`` (``make clean`` removes it); otherwise no disk cache. A file that
cannot be read (truncated, another numpy's format) is a miss and is written anew; a folder that
cannot be written only costs the next process the compilation. Files are written atomically, so
two worker processes compiling the same problem at once leave one whole file.
"""

from __future__ import annotations

import functools
import hashlib
import io
import os
import platform
import zipfile
from pathlib import Path

import numpy as np
import numpy.typing as npt

from study.common.atomic import write_bytes

#: the environment variable that names the cache folder (empty: no disk cache)
CACHE_ENV = "STUDY_CACHE_DIR"
#: the cache file format; part of every key, so that a change of layout never reads an old file
FORMAT = "qp-v1"


#: environment variables that choose BLAS kernels and threads or numpy's SIMD paths
_FLOATING_POINT_ENV = ("NPY_DISABLE_CPU_FEATURES", "NPY_ENABLE_CPU_FEATURES", "OPENBLAS_CORETYPE",
                       "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "MKL_CBWR")  # fmt: skip


def key(definition_digest: str, seed: int, *, compiler: str) -> str:
    """The file name (without suffix) of a compiled problem: its definition's digest, the affine
    check's seed and the digest of the compiler's source (``compiler``), with this file format,
    this Python and this process's floating point.

    The floating point is part of the key because the QP's matrices are computed in numpy (the
    condensed form's Hessian is a BLAS product), so another CPU, another BLAS kernel or numpy with
    its AVX-512 paths off (``make test-portable``) computes them to other last digits; a cache
    shared between such processes then hands each its own arrays, as it would compute them. The
    floating point is read as the CPU's model, numpy's enabled SIMD features and the variables
    that choose kernels and threads.
    """
    try:
        from numpy._core._multiarray_umath import __cpu_features__  # type: ignore[import-not-found]
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_features__  # type: ignore[import-not-found,no-redef]

    simd = sorted(name for name, on in __cpu_features__.items() if on)
    env = [(name, os.environ.get(name)) for name in _FLOATING_POINT_ENV]
    where = repr((platform.python_version(), platform.machine(), _cpu_model(), simd, env, np.__version__))
    part = hashlib.sha256(f"{compiler}{where}".encode()).hexdigest()[:16]
    return f"{definition_digest[:40]}-{part}-{seed}-{FORMAT}"


@functools.cache
def _cpu_model() -> str:
    """The CPU's model name (Linux's ``/proc/cpuinfo``; ``platform.processor()`` elsewhere)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def cache_folder() -> Path | None:
    """The folder compiled QPs are stored in (module docstring), or None for no disk cache."""
    named = os.environ.get(CACHE_ENV)
    if named is not None:
        return Path(named) if named else None
    return _checkout_cache()


@functools.cache
def _checkout_cache() -> Path | None:
    """``build/cache`` of the checkout the package runs from, or None if it runs from elsewhere."""
    checkout = Path(__file__).resolve().parents[2]
    project = checkout / "pyproject.toml"
    try:
        ours = project.is_file() and 'name = "gpmpc-study"' in project.read_text(encoding="utf-8")
    except OSError:
        ours = False
    return checkout / "build" / "cache" if ours else None


def _path(key: str) -> Path | None:
    folder = cache_folder()
    return None if folder is None else folder / "qp" / f"{key}.npz"


def load(key: str) -> dict[str, npt.NDArray[np.generic]] | None:
    """The arrays stored under ``key``, or None if there are none (or they cannot be read)."""
    path = _path(key)
    if path is None or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as stored:
            return {name: stored[name] for name in stored.files}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


def store(key: str, arrays: dict[str, npt.NDArray[np.generic]]) -> bool:
    """Write ``arrays`` under ``key`` (atomically); whether it was written. A folder that cannot be
    created or written is not an error: the cache only saves time."""
    path = _path(key)
    if path is None:
        return False
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # type: ignore[arg-type]
    try:
        write_bytes(buffer.getvalue(), path)
    except OSError:
        return False
    return True
