"""Where the compiled kernels are cached: one numba cache directory per version of the
project's kernel sources.

numba invalidates a cached function when its own file changes, not when a function
it calls from another file does.  After an update that changes, say,
``coop_model/planar_arm.py`` only, the cached simulator step of
``coop_sim/closed_chain.py`` would still run the old arm dynamics, and the compiled
closed loop would disagree with the Python one.  The cache therefore lives in a
directory named after a digest of every source file of the packages whose kernels
call one another (:data:`PACKAGES`): any change to any of them starts a fresh cache.
Base directory: ``NUMBA_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME/coop_kernels``
(``~/.cache/coop_kernels``).  Where it cannot be created, numba's default (next to
the sources) is left as it is.

Inside that directory a kernel is filed under its package's name
(:class:`PackageCacheLocator`), not under a hash of the absolute path numba would use:
the same sources installed twice (the venv's editable install and a ``colcon build``
of the workspace, say) share one compiled copy instead of compiling twice.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
from pathlib import Path
from typing import Iterable

from numba.core import config
from numba.core.caching import CacheImpl, UserProvidedCacheLocator

__all__ = ["PACKAGES", "source_digest", "kernel_cache_dir", "use_kernel_cache",
           "PackageCacheLocator"]

#: the packages with compiled kernels (numba functions that call across their files)
PACKAGES = ("coop_model", "coop_sim", "coop_control", "coop_ik", "coop_bringup", "coop_ros")


def _package_dirs() -> list[Path]:
    dirs = []
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            dirs.extend(Path(p) for p in spec.submodule_search_locations)
    return dirs


def source_digest(directories: Iterable[Path]) -> str:
    """SHA-256 of the names and contents of the ``*.py`` files in ``directories``."""
    digest = hashlib.sha256()
    for directory in directories:
        for path in sorted(Path(directory).glob("*.py")):
            digest.update(f"{Path(directory).name}/{path.name}\0".encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def kernel_cache_dir() -> Path:
    """The cache directory of this version of the sources (module docstring)."""
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "coop_kernels")
    return Path(base) / source_digest(_package_dirs())[:16]


class PackageCacheLocator(UserProvidedCacheLocator):
    """numba's cache locator for the kernels of :data:`PACKAGES`: ``CACHE_DIR/<package>``,
    whatever the absolute path of the installed sources.  Sound because ``CACHE_DIR``
    is already one directory per digest of these sources and numba stamps each entry
    with a hash of its file's contents.  Any other file is left to numba's own
    locators (None)."""

    @classmethod
    def get_suitable_cache_subpath(cls, py_file: str) -> str:
        return Path(py_file).resolve().parent.name

    @classmethod
    def from_function(cls, py_func, py_file: str):
        if Path(py_file).resolve().parent.name not in PACKAGES:
            return None
        return super().from_function(py_func, py_file)


def use_kernel_cache() -> Path | None:
    """Point numba's cache at :func:`kernel_cache_dir` (before any kernel is compiled
    or loaded), the project's kernels filed by :class:`PackageCacheLocator`; None, and
    numba's default kept, where it cannot be created."""
    try:
        directory = kernel_cache_dir()
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    config.CACHE_DIR = str(directory)
    if not config.CACHE_LOCATOR_CLASSES:       # numba's own list, ours first
        config.CACHE_LOCATOR_CLASSES = ",".join(
            [f"{__name__}.PackageCacheLocator"] + [c.__name__ for c in CacheImpl._locator_classes])
    return directory
