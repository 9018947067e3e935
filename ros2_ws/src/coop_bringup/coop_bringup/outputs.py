"""Where the runner writes, and what it may replace.

The runner never deletes or overwrites what it did not create in this run unless
told to (``--force``), and even then only what it recognises as its own output: a
bag directory (``metadata.yaml`` and ``.mcap`` files, nothing else) or an analysis
file (metrics.json, report.md, a PNG figure).  A name that becomes a path (a law
name under ``--bags``) must be one plain path component, so that it stays inside
the output directory.  A bag is recorded under a hidden staging name and renamed
into place only once complete: a failed run leaves the old bag untouched.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from coop_model.parameters import ParameterError

__all__ = ["child_path", "check_new_directory", "check_writable_directory", "check_replaceable", "staging_path", "commit",
           "ANALYSIS_FILES"]

#: files of an output directory that ``coop_bag analyze`` (re)writes
ANALYSIS_FILES = ("metrics.json", "report.md")


def child_path(root: Path, name: str, what: str) -> Path:
    """``root / name`` for a ``name`` that is one plain path component."""
    if (not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name
            or name.startswith(".") or name != name.strip()):
        raise ParameterError(f"{what} {name!r} cannot name a directory inside {root}: use a "
                             f"plain name (letters, digits, '_', '-'; no '/', no leading '.')")
    return root / name


def _is_bag(path: Path) -> bool:
    if not path.is_dir() or path.is_symlink() or not (path / "metadata.yaml").is_file():
        return False
    return all(entry.is_file() and not entry.is_symlink()
               and (entry.name == "metadata.yaml" or entry.suffix == ".mcap")
               for entry in path.iterdir())


def check_writable_directory(path: Path, what: str) -> None:
    """``path`` is a writable directory, or can be created as one."""
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ParameterError(f"{what} {path}: {existing} is not a directory")
    try:    # a real probe: as root, os.access says yes to /proc
        os.rmdir(tempfile.mkdtemp(prefix=".coop-probe-", dir=existing))
    except OSError as exc:
        raise ParameterError(f"{what} {path}: {existing} is not a writable directory "
                             f"({exc.strerror})") from None


def check_new_directory(path: Path, what: str) -> None:
    """A directory to create: it must not exist, and its parent must be a writable
    directory (or creatable)."""
    if path.exists() or path.is_symlink():
        raise ParameterError(f"{what} {path} already exists: choose another path or remove it")
    check_writable_directory(path.parent, what)


def check_replaceable(path: Path, force: bool) -> None:
    """``path`` may be written: it does not exist, or ``force`` is given and it is a
    bag or an analysis file of ours (a ParameterError names it otherwise)."""
    if not (path.exists() or path.is_symlink()):
        return
    ours = _is_bag(path) if path.is_dir() else (
        path.is_file() and (path.name in ANALYSIS_FILES or path.suffix == ".png"))
    if not force:
        raise ParameterError(f"{path} already exists (from an earlier run?): pass --force to "
                             f"replace it, or choose another --bags directory")
    if not ours:
        raise ParameterError(f"{path} exists and is not a bag or result of this project "
                             f"(it holds other files): not replacing it, even with --force")


def staging_path(final: Path) -> Path:
    """The hidden directory a bag is recorded into before it replaces ``final``."""
    return final.with_name(f".{final.name}.recording-{os.getpid()}")


def commit(staging: Path, final: Path) -> None:
    """Move a complete recording into place, replacing the (checked) old bag."""
    if final.exists():
        shutil.rmtree(final)
    staging.rename(final)
