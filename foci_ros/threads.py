"""Thread pools of the native libraries in this process (OpenBLAS, OpenMP): find them, size them.

numpy and SciPy each load their own OpenBLAS, which starts one worker per core; an OpenMP
runtime (libgomp, libomp, libiomp5) keeps one per core too. The planner's matrices are small
(an NLP of a few hundred variables, (K, 4) sample arrays), so a wide pool buys nothing there,
while a library that does split a call over it wakes every worker and leaves them spinning.
:func:`limit` sets every pool already loaded to ``n`` threads through the libraries' own
calls (``openblas_set_num_threads``, ``omp_set_num_threads``), so no environment variable is
needed and it works after the libraries have started; ``planning.cpu_threads`` is the
parameter (0 leaves the pools as the libraries chose).

Nothing here imports numpy: :func:`pools` reads ``/proc/self/maps`` (Linux; elsewhere it finds
nothing and :func:`limit` does nothing).
"""
from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass

#: OpenBLAS builds rename their API: numpy's wheels ship ``scipy_openblas64_`` (symbols
#: ``scipy_openblas_*64_``), SciPy's ``scipy_openblas`` (``scipy_openblas_*``), CasADi and
#: distributions the plain names
_OPENBLAS_NAMES = (("", ""), ("", "64_"), ("scipy_", ""), ("scipy_", "64_"))
_OPENMP_LIBS = ("libgomp", "libomp", "libiomp")


@dataclass
class Pool:
    """One thread pool of a loaded library.

    Attributes:
        kind: ``openblas`` or ``openmp``.
        path: the shared object's file.
        threads: its current thread count (OpenMP: the calling thread's ``omp_get_max_threads``).
        detail: OpenBLAS's build string (``openblas_get_config``), e.g. whether it is
            single-threaded; empty for OpenMP.
    """
    kind: str
    path: str
    threads: int
    detail: str = ""


def _loaded_objects() -> list[str]:
    """Paths of the shared objects mapped into this process (Linux), in load order."""
    try:
        with open("/proc/self/maps") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return []
    seen: dict[str, None] = {}
    for line in lines:
        parts = line.split(None, 5)
        if len(parts) == 6 and ".so" in parts[5] and parts[5].startswith("/"):
            seen.setdefault(parts[5].strip(), None)
    return list(seen)


def _open(path: str):
    """The already-loaded library at ``path`` (never loads a new one), or None."""
    try:
        return ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_LOCAL)
    except OSError:
        return None


def _openblas_api(lib):
    """(get, set, config) functions of an OpenBLAS build, or None if ``lib`` is none."""
    for pre, suf in _OPENBLAS_NAMES:
        get = getattr(lib, f"{pre}openblas_get_num_threads{suf}", None)
        put = getattr(lib, f"{pre}openblas_set_num_threads{suf}", None)
        if get is not None and put is not None:
            cfg = getattr(lib, f"{pre}openblas_get_config{suf}", None)
            get.restype, get.argtypes = ctypes.c_int, []
            put.restype, put.argtypes = None, [ctypes.c_int]
            if cfg is not None:
                cfg.restype, cfg.argtypes = ctypes.c_char_p, []
            return get, put, cfg
    return None


def _handles() -> list[tuple[str, str, object]]:
    """(kind, path, api) of every pool library loaded; api: OpenBLAS (get, set, config) or the
    OpenMP library."""
    out, seen = [], set()
    # a library linked against OpenBLAS (SciPy's cython_blas) resolves its symbols too: count
    # each OpenBLAS once, by the address of its set function, under its own file's name
    paths = sorted(_loaded_objects(), key=lambda p: "openblas" not in os.path.basename(p).lower())
    for path in paths:
        name = os.path.basename(path)
        if "blas" in name.lower():
            lib = _open(path)
            api = _openblas_api(lib) if lib is not None else None
            if api is not None:
                addr = ctypes.cast(api[1], ctypes.c_void_p).value
                if addr not in seen:
                    seen.add(addr)
                    out.append(("openblas", path, api))
        elif name.startswith(_OPENMP_LIBS):
            lib = _open(path)
            if lib is not None and hasattr(lib, "omp_set_num_threads") and hasattr(lib, "omp_get_max_threads"):
                lib.omp_get_max_threads.restype = ctypes.c_int
                lib.omp_set_num_threads.argtypes = [ctypes.c_int]
                out.append(("openmp", path, lib))
    return out


def _describe(handles) -> list[Pool]:
    out = []
    for kind, path, api in handles:
        if kind == "openblas":
            get, _, cfg = api
            detail = cfg().decode(errors="replace").strip() if cfg is not None else ""
            out.append(Pool(kind, path, int(get()), detail))
        else:
            out.append(Pool(kind, path, int(api.omp_get_max_threads())))
    return out


def pools() -> list[Pool]:
    """Every OpenBLAS / OpenMP pool loaded in this process and its current size."""
    return _describe(_handles())


#: each pool's size when this module first saw it (what ``limit(0)`` goes back to), by path
_original: dict[str, int] = {}


def limit(n: int) -> list[Pool]:
    """Set every loaded OpenBLAS pool, and the calling thread's OpenMP pools, to ``n`` threads.

    Args:
        n: threads per pool (>= 1); 0 gives each pool back the size it had when this module
            first saw it (the library's own choice).
    Returns:
        the pools afterwards (:func:`pools`).
    Libraries loaded later keep their own sizes until the next call; OpenMP's count is per
    calling thread (OpenMP's rule), OpenBLAS's per process.
    """
    if n < 0:
        raise ValueError(f"thread count must be >= 0, got {n}")
    handles = _handles()
    for kind, path, api in handles:
        if kind == "openblas":
            get, put = api[0], api[1]
        else:
            get, put = api.omp_get_max_threads, api.omp_set_num_threads
        first = _original.setdefault(path, int(get()))
        want = int(n) if n > 0 else first
        if int(get()) != want:
            put(want)
    return _describe(handles)


def process_threads() -> int:
    """Threads of this process (``/proc/self/status``; 0 where unreadable)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Threads:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0
