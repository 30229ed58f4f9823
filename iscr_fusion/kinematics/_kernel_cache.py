"""The on-disk cache of the compiled (numba) kernels: where it lives, whom it trusts, and damage.

numba's cache is a folder of pickles (an index ``*.nbi`` per kernel and compiled code ``*.nbc``),
and loading a pickle runs whatever it says.  So the cache of :mod:`~iscr_fusion.kinematics._compiled`

* lives in a folder of the user's own: ``$NUMBA_CACHE_DIR`` when set, else
  ``$XDG_CACHE_HOME/iscr-fusion/numba``, else ``~/.cache/iscr-fusion/numba`` (created with mode
  0700), never ``__pycache__`` inside the installed package (read-only, or shared by every user);
* is used only when that folder and the kernels' subfolder belong to the user and no one else
  may write to them, and every folder above is the user's or root's and not writable by others
  (unless sticky, as ``/tmp``); otherwise the kernels are compiled in memory for this run, and one
  line on stderr says why;
* survives damage: an index or code file that cannot be read back (truncated, random bytes,
  zero length, unreadable) is removed and the kernel compiled again and saved, with one line on
  stderr per run; a cache that cannot be written (a full disk) costs a compile, never the run.

Nothing here raises: every problem is a line (:func:`note`) and a slower start.
"""

from __future__ import annotations

import errno
import importlib
import inspect
import os
import stat
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..safeio import warn

_caching: Any = importlib.import_module("numba.core.caching")  # numba's own classes (not annotated)
FunctionCache: Any = _caching.FunctionCache

__all__ = ["cache_root", "cached", "note", "unsafe_folder"]

_SAID: set[str] = set()


def note(kind: str, line: str) -> None:
    """Write ``iscr-fusion: warning: {line}`` to stderr, once per run for each ``kind``."""
    if kind in _SAID:
        return
    _SAID.add(kind)
    warn(line)


def unsafe_folder(path: Path, own: bool = True) -> str | None:
    """Why the folder ``path`` cannot hold trusted pickles, or None: it must be a folder of this
    user (``own``) not writable by group or others; each folder above it must belong to this user
    or root and be writable by no one else unless sticky (``/tmp``)."""
    uid = os.geteuid()
    try:
        real = path.resolve()
        chain = [real, *real.parents]
        for i, p in enumerate(chain):
            st = os.stat(p)
            if i == 0 and own:
                if not stat.S_ISDIR(st.st_mode):
                    return f"{p} is not a folder"
                if st.st_uid != uid:
                    return f"{p} belongs to another user"
                if st.st_mode & 0o022:
                    return f"{p} may be written by others (chmod go-w it)"
            elif st.st_uid not in (0, uid):
                return f"{p} belongs to another user"
            elif st.st_mode & 0o022 and not st.st_mode & stat.S_ISVTX:
                return f"{p} may be written by others"
    except (OSError, RuntimeError) as exc:
        return f"{path}: {getattr(exc, 'strerror', None) or exc}"
    return None


def cache_root() -> tuple[Path | None, str]:
    """The cache folder (created if missing) and ``""``, or None and why there is no cache."""
    given = os.environ.get("NUMBA_CACHE_DIR", "")
    if given:
        root = Path(given)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME", "")
        home = os.path.expanduser("~")
        base = Path(xdg) if os.path.isabs(xdg) else Path(home) / ".cache" if os.path.isabs(home) else None
        if base is None:
            return None, "no home folder (set XDG_CACHE_HOME or NUMBA_CACHE_DIR)"
        root = base / "iscr-fusion" / "numba"
    try:
        root.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        return None, f"{root}: cannot create it ({exc.strerror or exc})"
    problem = unsafe_folder(root)
    return (None, problem) if problem else (root, "")


ROOT, WHY = cache_root()


class _Locator(_caching._SourceFileBackedLocatorMixin, _caching._CacheLocator):  # type: ignore[misc]  # numba is untyped
    """The kernels of one source file cache in ``ROOT/<numba's subfolder for that file>``."""

    def __init__(self, py_func: Callable[..., Any], py_file: str) -> None:
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = os.path.join(str(ROOT), self.get_suitable_cache_subpath(py_file))

    def get_cache_path(self) -> str:
        return self._cache_path

    def ensure_cache_path(self) -> None:
        path = Path(self._cache_path)
        path.mkdir(mode=0o700, exist_ok=True)
        problem = unsafe_folder(path)
        if problem:
            raise PermissionError(errno.EACCES, problem)
        tempfile.TemporaryFile(dir=path).close()


class _Impl(_caching.CompileResultCacheImpl):  # type: ignore[misc]  # numba is untyped
    """numba's cache of compile results, located only by :class:`_Locator` (never by numba's
    list of locators, nor by ``NUMBA_CACHE_LOCATOR_CLASSES``)."""

    def __init__(self, py_func: Callable[..., Any]) -> None:
        self._lineno = py_func.__code__.co_firstlineno
        source = inspect.getfile(py_func)
        locator = _Locator(py_func, source)
        locator.ensure_cache_path()  # OSError: no cache
        self._locator = locator
        modname = os.path.splitext(os.path.basename(source))[0]
        self._filename_base = self.get_filename_base(f"{modname}.{py_func.__qualname__}", getattr(sys, "abiflags", ""))


def _interrupt(exc: BaseException) -> bool:
    """A Ctrl-C or SIGTERM that arrived inside numba's C code (wrapped in a ``SystemError``)."""
    return isinstance(exc, MemoryError) or isinstance(exc.__cause__ or exc.__context__, KeyboardInterrupt)


class _CheckedCache(FunctionCache):  # type: ignore[misc]  # numba is untyped
    """numba's per-kernel cache, which treats a file it cannot read back as missing (and removes
    it), and a file it cannot write as not cached."""

    _impl_class = _Impl

    def _files(self) -> list[Path]:
        index = Path(self._cache_file._index_path)
        base = index.name[: -len(".nbi")]
        return [index, *index.parent.glob(f"{base}.*.nbc")]

    def load_overload(self, sig: Any, target_context: Any) -> Any:
        try:
            return super().load_overload(sig, target_context)
        except Exception as exc:  # any damage: UnpicklingError, EOFError, ValueError, TypeError, ...
            if _interrupt(exc):
                raise
            reason = f"{type(exc).__name__}: {' '.join(str(exc).split())[:80]}".rstrip(": ")
            try:
                for f in self._files():
                    f.unlink(missing_ok=True)
            except OSError:
                self.disable()
            note("cache-damaged", f"the compiled-kernel cache in {self._cache_path} was damaged ({reason}); "
                                  "rebuilding it")
            return None

    def save_overload(self, sig: Any, data: Any) -> None:
        try:
            super().save_overload(sig, data)
        except Exception as exc:  # a full disk, a folder made read-only, a damaged index
            if _interrupt(exc):
                raise
            self.disable()
            note("cache-unwritable", f"cannot write the compiled-kernel cache in {self._cache_path} "
                                     f"({getattr(exc, 'strerror', None) or type(exc).__name__}); compiling "
                                     "without it")


def cached(dispatcher: Any, fn: Callable[..., Any]) -> Any:
    """The numba ``dispatcher`` of ``fn`` with the checked on-disk cache (see the module
    docstring), or without one when there is no trusted folder (said in one line)."""
    if ROOT is None:
        note("cache-none", f"compiled-kernel cache not used ({WHY}); compiling the kernels for this run")
        return dispatcher
    try:
        dispatcher._cache = _CheckedCache(fn)
    except (OSError, RuntimeError) as exc:
        note("cache-none", f"compiled-kernel cache not used ({getattr(exc, 'strerror', None) or exc}); "
                           "compiling the kernels for this run")
    return dispatcher
