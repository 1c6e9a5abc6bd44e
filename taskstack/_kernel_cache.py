"""One compiled-kernel cache for every install of the same taskstack: kernels compile once per machine.

numba caches a compiled function next to its source (``__pycache__``) or, where that is not writable, in a
directory named after the source's absolute path. Either way a second install — a non-editable one,
another virtual environment, a reinstall with another extra — pays the compilation again (about a minute
on a 2-core machine). :class:`SharedKernelCacheLocator` files taskstack's kernels under the package's
version, a digest of every kernel source, and the module's path *inside the package* instead::

    $TASKSTACK_CACHE_DIR (default ~/.cache/taskstack)/kernels/<version>/<kernel-source digest>/<module path>/

The digest is there because numba checks a cached function only against its *own* source file: a kernel
compiled with another module's kernel inlined (the hierarchy's level step calls the dual active set and the
linear algebra of two other files) would load stale after an edit of that other file alone. Keyed by the
content of every kernel source, an edit anywhere compiles everything again, and two checkouts of the same
version never share an entry. The locator is installed by ``import taskstack`` before any kernel module is
imported; a ``NUMBA_CACHE_DIR`` set by the user takes precedence, and where the shared directory is not
writable numba's own locators take over.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

from numba.core import caching

_PACKAGE_ROOT = Path(__file__).resolve().parent


def cache_root() -> Path:
    """The shared cache's root: ``$TASKSTACK_CACHE_DIR``, else ``$XDG_CACHE_HOME/taskstack`` or ``~/.cache/taskstack``."""
    explicit = os.environ.get("TASKSTACK_CACHE_DIR")
    if explicit:
        return Path(explicit).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "taskstack"


def kernel_sources() -> list[Path]:
    """Every taskstack module that defines compiled kernels (its text names numba's ``njit``), sorted."""
    return sorted(p for p in _PACKAGE_ROOT.rglob("*.py") if "njit" in p.read_text(encoding="utf-8"))


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 (16 hex digits) of the paths and contents of :func:`kernel_sources`; read once per process."""
    digest = hashlib.sha256()
    for path in kernel_sources():
        digest.update(path.relative_to(_PACKAGE_ROOT).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def kernel_cache_dir(version: str) -> Path:
    """Where the kernels of taskstack ``version`` with these kernel sources are cached (module docstring)."""
    return cache_root() / "kernels" / version / source_digest()


class SharedKernelCacheLocator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
    """numba cache locator for taskstack's own modules: one directory per version and module, whatever the
    install's location (module docstring)."""

    version = "unknown"

    def __init__(self, py_func, py_file):
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        relative = Path(py_file).resolve().relative_to(_PACKAGE_ROOT).with_suffix("")
        self._cache_path = str(kernel_cache_dir(self.version) / "_".join(relative.parts))

    def get_cache_path(self) -> str:
        return self._cache_path

    @classmethod
    def from_function(cls, py_func, py_file):
        try:
            Path(py_file).resolve().relative_to(_PACKAGE_ROOT)
        except (ValueError, OSError):
            return None  # not a taskstack module: numba's own locators decide
        return super().from_function(py_func, py_file)


def install(version: str) -> None:
    """Put :class:`SharedKernelCacheLocator` first in numba's locator list (after a user's ``NUMBA_CACHE_DIR``)."""
    SharedKernelCacheLocator.version = version
    classes = caching.CacheImpl._locator_classes
    if SharedKernelCacheLocator in classes:
        return
    position = 1 if classes and classes[0] is caching.UserProvidedCacheLocator else 0
    classes.insert(position, SharedKernelCacheLocator)
