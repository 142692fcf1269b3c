"""`kernel`: numba's ``njit`` with an on-disk cache keyed on everything a kernel is built from.

numba's own ``cache=True`` keys a cached function on its own source file and
bytecode only. A kernel that calls (or inlines) compiled functions of other
modules — the rig's tick calls `spatialkey.fast` and `driver.kinematics` —
keeps its cache entry when those modules change, so after an edit or an
upgrade the old kernel could be served. And with no writable cache location
at all, ``cache=True`` makes the import itself fail ("cannot cache function:
no locator available").

Here every kernel's cache lives in a folder named by one key, a SHA-256 over:
the source of the kernel's module, of every module whose compiled functions
it reaches (found from the globals its code names, transitively) and of every
module of its package it takes a constant from (found by identity, so not
for the small ints and strings CPython shares: a kernel that takes such a
constant from a module none of whose compiled functions it calls should name
that module's function or pass the value in),
this module's source, and the Python, numba, llvmlite and numpy versions and
the CPU. The same key is the cache index's source stamp. Anything different
is a different folder: never a stale entry, and two installs side by side do
not evict each other (while each is used at least once a month; see the pruning
below). The folder is the first writable one of
``$NUMBA_CACHE_DIR/spatialkey``, ``__pycache__/spatialkey-jit`` next to the
kernel's package, ``$XDG_CACHE_HOME/spatialkey`` (default ``~/.cache``); if
none is writable the kernel is compiled in each process instead (slower to
start, never broken) and `cache_location()` says so. A cache file that cannot be
read (cut off by a crash or a full disk) is compiled again and saved over, and a
save that fails (a full disk) leaves the kernel uncached for the process: never
a failed run, and one `CacheWarning` line says which.

This hooks numba's extension point for where a cache lives (a cache
*locator*, `numba.core.caching._CacheLocator`, the class numba's own
``NUMBA_CACHE_LOCATOR_CLASSES`` setting takes) into one dispatcher at a time,
rather than the process-wide locator list, so other numba users in the process
are untouched. It and `is_ready` use numba's caching classes, which are not
public API: `tests/spatialkey/test_jit.py` checks hits, misses and
invalidation against the installed numba.

Old keys are pruned (`prune_stale`): each process that files a kernel under a
key touches that folder's `LAST_USED` stamp, and a kernel's files in a sibling
key folder whose stamp (or, for folders older than stamps, newest entry) is
more than `PRUNE_AFTER_S` (30 days) old are removed, the folder too once
nothing else is in it. Never while another process may use them: a folder in
use is touched by every process that uses it, an install side by side keeps its
own within a month of use, and one found stale after all costs its kernel a
compile (numba takes a vanished index or data file as a cache miss, and makes
the folder again to save). Only this kernel's own files go, one atomic unlink
each, so a folder several kernels share loses nothing of the others'; a name
that is not a key folder is never touched; and a prune that fails is ignored:
it is housekeeping, never a reason for a run to fail.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import os
import platform
import re
import sys
import threading
import time
import types
import warnings
from pathlib import Path
from typing import ClassVar

import llvmlite
import numba
import numpy as np
from numba.core import caching, config
from numba.core.dispatcher import Dispatcher

#: Kernels whose cache folder was not writable: they compile in every process.
UNCACHED: list[str] = []
#: A key folder last used longer ago than this loses the files of kernels now filed elsewhere.
PRUNE_AFTER_S = 30 * 24 * 3600.0
#: The stamp file each process using a key folder touches (its mtime is "last used").
LAST_USED = "last-used"
_KEY_FOLDER = re.compile(r"[0-9a-f]{24}")
_SOURCES: dict[str, bytes] = {}


def _source(module: str) -> bytes:
    if module not in _SOURCES:
        spec = importlib.util.find_spec(module)
        origin = spec.origin if spec is not None else None
        try:
            with open(origin, "rb") as f:
                _SOURCES[module] = f.read()
        except (OSError, TypeError):
            _SOURCES[module] = f"<no source for {module}>".encode()
    return _SOURCES[module]


def _reached_modules(func, seen: set[str]) -> set[str]:
    """The modules of `func`, of every compiled function its code names (transitively), and
    of every constant it names that was imported from another module of its package (numba
    freezes a global's value into the machine code: ``from driver.kinematics import
    SINGULAR_BAND`` makes driver/kinematics.py part of what the kernel is built from)."""
    seen.add(func.__module__)
    package = func.__module__.partition(".")[0]
    codes = [func.__code__]
    while codes:
        code = codes.pop()
        codes += [c for c in code.co_consts if isinstance(c, types.CodeType)]
        for name in code.co_names:
            if name not in func.__globals__:
                continue
            value = func.__globals__[name]
            if isinstance(value, Dispatcher):
                if value.py_func.__module__ not in seen:
                    _reached_modules(value.py_func, seen)
            elif not isinstance(value, types.ModuleType | type | types.FunctionType | str
                                | bool | None) and not _interned_int(value):
                seen.update(m for m, mod in list(sys.modules.items())
                            if m.partition(".")[0] == package and m != func.__module__
                            and getattr(mod, name, None) is value)
    return seen


def _interned_int(value) -> bool:
    """CPython shares small ints, so `is` cannot tell which module such a constant is from."""
    return isinstance(value, int) and -5 <= value <= 256


def build_key(func) -> str:
    """The hex key a kernel's cache is filed under (see the module docstring)."""
    h = hashlib.sha256()
    for part in (sys.version, numba.__version__, llvmlite.__version__, np.__version__,
                 platform.machine()):
        h.update(part.encode() + b"\0")
    for module in sorted(_reached_modules(func, set()) | {__name__}):
        h.update(module.encode() + b"\0" + _source(module) + b"\0")
    return h.hexdigest()


def _candidate_folders(py_file: str) -> list[Path]:
    folders = []
    if config.CACHE_DIR:
        folders.append(Path(config.CACHE_DIR) / "spatialkey")
    folders.append(Path(py_file).resolve().parent / "__pycache__" / "spatialkey-jit")
    home = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    folders.append(Path(home) / "spatialkey")
    return folders


class _KeyedLocator(caching._CacheLocator):
    """Files a kernel under its build key in the first writable candidate folder."""

    def __init__(self, py_func, folder: Path, key: str):
        self._lineno = py_func.__code__.co_firstlineno
        self._path = str(folder / key[:24])
        self._key = key

    def get_cache_path(self):
        return self._path

    def get_source_stamp(self):
        return self._key

    def get_disambiguator(self):
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        key = build_key(py_func)
        for folder in _candidate_folders(py_file):
            locator = cls(py_func, folder, key)
            try:
                locator.ensure_cache_path()
                Path(locator._path, LAST_USED).touch()
            except OSError:
                continue
            prune_stale(folder, key, _file_prefix(py_func, py_file))
            return locator
        return None


def _file_prefix(py_func, py_file) -> str:
    """How numba's cache file names for `py_func` begin, whatever its line number
    (`numba.core.caching.CacheImpl.get_filename_base`: module file stem, qualname, '-')."""
    qualname = py_func.__qualname__.replace("<", "").replace(">", "")
    return f"{Path(py_file).stem}.{qualname}-"


def _last_used_s(folder: str) -> float:
    """When a key folder was last used: its stamp's mtime, else (a folder from before the
    stamps) the newest mtime of the folder and what is in it."""
    try:
        return os.stat(os.path.join(folder, LAST_USED)).st_mtime
    except FileNotFoundError:
        return max([os.stat(folder).st_mtime,
                    *(e.stat().st_mtime for e in os.scandir(folder) if e.is_file())])


def prune_stale(folder: Path, key: str, prefix: str, *, max_age_s: float = PRUNE_AFTER_S,
                now_s: float | None = None) -> list[str]:
    """Remove the files starting with `prefix` (one kernel's index and data) from every key
    folder in `folder` but `key`'s that was last used more than `max_age_s` ago, and each
    such folder left with nothing else in it. Returns the paths removed; never raises."""
    removed: list[str] = []
    try:
        now_s = time.time() if now_s is None else now_s
        stale = [e.path for e in os.scandir(folder)
                 if _KEY_FOLDER.fullmatch(e.name) and e.name != key[:24]
                 and e.is_dir(follow_symlinks=False)
                 and now_s - _last_used_s(e.path) > max_age_s]
    except Exception:  # housekeeping only: a folder that cannot be read is left as it is
        return removed
    for path in stale:
        try:
            # The index before the data: a process loading meanwhile finds no entry and
            # compiles, rather than an entry whose data is gone (also a miss, in numba).
            names = sorted((n for n in os.listdir(path)
                            if n.startswith(prefix) and n.endswith((".nbi", ".nbc"))),
                           key=lambda n: not n.endswith(".nbi"))
            for name in names:
                os.unlink(os.path.join(path, name))
                removed.append(os.path.join(path, name))
            if set(os.listdir(path)) <= {LAST_USED}:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(os.path.join(path, LAST_USED))
                os.rmdir(path)  # fails, and is left, if another process wrote in it meanwhile
                removed.append(path)
        except Exception:  # as above: the next run tries again
            continue
    return removed


class _KeyedImpl(caching.CompileResultCacheImpl):
    _locator_classes: ClassVar[list] = [_KeyedLocator]


class CacheWarning(UserWarning):
    """The cache could not be used as it is: a damaged file (compiled again, which mends
    it) or a folder that takes no more (a full disk: the kernel runs uncached)."""


_SAID: set[tuple[str, str]] = set()  # (what, cache folder): each said once a process


def _say_once(what: str, folder: str, message: str) -> None:
    if (what, folder) not in _SAID:
        _SAID.add((what, folder))
        warnings.warn(message, CacheWarning, stacklevel=3)


class _KeyedCache(caching.FunctionCache):
    """numba's function cache, filed by `_KeyedLocator`, that never fails a run: a cache
    file it cannot read is a miss (compiled, and saved over it), and a save that fails
    (a full disk) leaves the kernel compiled in this process only. Either is said in one
    `CacheWarning`, once a process for each cache folder."""

    _impl_class = _KeyedImpl

    def load_overload(self, sig, target_context):
        try:
            return super().load_overload(sig, target_context)
        except Exception as exc:  # cut off by a crash or a full disk, or not numba's at all
            try:
                self._cache_file._load_index()
            except Exception:  # the index itself: a fresh one is saved after the compile
                with contextlib.suppress(OSError):
                    os.unlink(self._cache_file._index_path)
            folder = str(Path(self.cache_path).parent)
            _say_once("damaged", folder, f"a file of the compiled-code cache in {folder} is "
                                         f"damaged ({type(exc).__name__}: {exc}); compiling "
                                         "again (about 10 s), which mends it")
            return None

    def save_overload(self, sig, data):
        try:
            super().save_overload(sig, data)
        except Exception as exc:  # a full disk, a folder gone read-only
            self.disable()
            folder = str(Path(self.cache_path).parent)
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            _say_once("unsaved", folder, f"cannot save compiled code in {folder} ({reason}): "
                                         "running uncached, so the next run compiles again "
                                         "(about 10 s); free space there, or set "
                                         "NUMBA_CACHE_DIR to a folder with room")


def kernel(func=None, /, **options):
    """``numba.njit(**options)`` (``cache`` is ours: always on where a folder is writable).

    Use as ``@kernel`` or ``@kernel(inline="always")``."""
    options.pop("cache", None)

    def wrap(f):
        dispatcher = numba.njit(**options)(f)
        try:
            dispatcher._cache = _KeyedCache(f)
        except RuntimeError:  # no writable folder: numba's "no locator available"
            UNCACHED.append(f"{f.__module__}.{f.__qualname__}")
        return dispatcher

    return wrap if func is None else wrap(func)


def cache_location(dispatcher) -> str | None:
    """The folder a kernel's cache is in, or None when it compiles in every process."""
    cache = dispatcher._cache
    return cache.cache_path if isinstance(cache, _KeyedCache) else None


def is_ready(dispatcher, args) -> bool:
    """True if calling `dispatcher(*args)` needs no compiling: it is compiled in this
    process for these argument types, or its cache holds them."""
    sig = tuple(numba.typeof(a) for a in args)
    if sig in dispatcher.overloads:
        return True
    cache = dispatcher._cache
    if not isinstance(cache, _KeyedCache):
        return False
    try:
        codegen = dispatcher.targetctx.codegen()
        return cache._index_key(sig, codegen) in cache._cache_file._load_index()
    except Exception:  # an unreadable index: the call will compile
        return False


def run_interruptibly(work, poll_s: float = 0.1) -> None:
    """Run `work()` in a worker thread while this one waits in `poll_s` slices, so a
    signal handler (Ctrl-C's KeyboardInterrupt) runs here within `poll_s` even while the
    compiler holds the worker for seconds; `work`'s exception is raised here. Interrupted,
    the worker (a daemon) is left to finish or die with the process; it holds nothing
    but numba's own lock."""
    failed: list[BaseException] = []

    def target():
        try:
            work()
        except BaseException as exc:  # handed to the waiting thread
            failed.append(exc)

    worker = threading.Thread(target=target, name="spatialkey-compile", daemon=True)
    worker.start()
    while worker.is_alive():
        worker.join(poll_s)
    if failed:
        raise failed[0]


def signatures(dispatcher) -> int:
    """How many argument-type specialisations `dispatcher` has compiled or loaded."""
    return len(dispatcher.overloads)


__all__ = ["LAST_USED", "PRUNE_AFTER_S", "UNCACHED", "CacheWarning", "build_key", "cache_location",
           "is_ready", "kernel", "prune_stale", "run_interruptibly", "signatures"]
