"""Where the tools write, and what they may replace.

Nothing is deleted or overwritten that this run did not create unless the user asks
(``--force``), and even then only what is recognisably this project's output, judged
by content, not by name: a bag directory (``metadata.yaml`` of rosbag2 and ``.mcap``
files, nothing else), a ``metrics.json`` of ``coop_bag analyze`` (a JSON object with
``laws``), a ``report.md`` it wrote (its title line), a PNG image.  A link is never
followed nor replaced.  A name that becomes a path (a law name under ``--bags``) must
be one plain path component, so that it stays inside the output directory.  A bag is
recorded under a hidden staging directory and moved into place only once complete: a
failed run leaves the old bag untouched.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from coop_model.parameters import ParameterError

__all__ = ["child_path", "check_new_directory", "check_writable_directory", "check_replaceable",
           "check_results_directory", "staging_path", "commit", "ANALYSIS_FILES", "REPORT_TITLE"]

#: files of an output directory that ``coop_bag analyze`` (re)writes, besides PNG figures
ANALYSIS_FILES = ("metrics.json", "report.md")
#: the title line every report.md of ``coop_bag analyze`` holds
REPORT_TITLE = "# Cooperative manipulation: comparison of the control laws"
_PNG = b"\x89PNG\r\n\x1a\n"


def child_path(root: Path, name: str, what: str) -> Path:
    """``root / name`` for a ``name`` that is one plain path component."""
    if (not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name
            or name.startswith(".") or name != name.strip()):
        raise ParameterError(f"{what} {name!r} cannot name a directory inside {root}: use a "
                             f"plain name (letters, digits, '_', '-'; no '/', no leading '.')")
    return root / name


def check_writable_directory(path: Path, what: str) -> None:
    """``path`` is a writable directory, or can be created as one."""
    if not str(path):
        raise ParameterError(f"{what}: an empty path (give a directory)")
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ParameterError(f"{what} {path}: {existing} exists and is not a directory")
    try:    # a real probe: as root, os.access says yes to /proc
        os.rmdir(tempfile.mkdtemp(prefix=".coop-probe-", dir=existing))
    except OSError as exc:
        raise ParameterError(f"{what} {path}: cannot create anything in {existing} "
                             f"({exc.strerror})") from None


def check_new_directory(path: Path, what: str) -> None:
    """A directory to create: it must not exist, and its parent must be a writable
    directory (or creatable)."""
    if not str(path) or str(path) in (".", ".."):
        raise ParameterError(f"{what}: {str(path)!r} is not a new directory (give a path)")
    if path.exists() or path.is_symlink():
        raise ParameterError(f"{what} {path} already exists: choose another path or remove it")
    check_writable_directory(path.parent, what)


def _is_bag(path: Path) -> bool:
    if not (path / "metadata.yaml").is_file():
        return False
    if "rosbag2_bagfile_information" not in (path / "metadata.yaml").read_text(errors="replace"):
        return False
    return all(entry.is_file() and not entry.is_symlink()
               and (entry.name == "metadata.yaml" or entry.suffix == ".mcap")
               for entry in path.iterdir())


def _is_ours(path: Path) -> bool:
    """Whether ``path`` (no link) is output of this project, by its content."""
    try:
        if path.is_dir():
            return _is_bag(path)
        if path.suffix == ".png":
            with path.open("rb") as handle:
                return handle.read(len(_PNG)) == _PNG
        if path.name == "metrics.json":
            document = json.loads(path.read_text(encoding="utf-8"))
            return isinstance(document, dict) and isinstance(document.get("laws"), dict)
        if path.name == "report.md":
            return REPORT_TITLE in path.read_text(encoding="utf-8").splitlines()[:4]
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return False


def check_replaceable(path: Path, force: bool) -> None:
    """``path`` may be written: it does not exist, or ``force`` is given and it is
    output of this project (a ParameterError names it otherwise)."""
    if path.is_symlink():
        raise ParameterError(f"{path} is a link: not following or replacing it")
    if not path.exists():
        return
    if not force:
        raise ParameterError(f"{path} already exists (from an earlier run?): pass --force to "
                             f"replace it, or choose another output directory")
    if not _is_ours(path):
        raise ParameterError(f"{path} exists and is not a bag or result of this project: "
                             f"not replacing it, even with --force")


def check_results_directory(out: Path, force: bool) -> None:
    """``out`` may receive an analysis: it is a writable directory (or creatable) whose
    metrics.json, report.md and PNG files may be replaced (:func:`check_replaceable`)."""
    if out.is_symlink() and not out.is_dir():
        raise ParameterError(f"{out} is a link: not following it")
    check_writable_directory(out, "output directory")
    if out.is_dir():
        for entry in out.iterdir():
            if entry.name in ANALYSIS_FILES or entry.suffix == ".png":
                check_replaceable(entry, force)


def staging_path(final: Path) -> Path:
    """Where a bag is recorded before it replaces ``final``: a directory of the same
    name (its files are named after it) inside a hidden directory beside it."""
    return final.parent / f".{final.name}.recording-{os.getpid()}" / final.name


def commit(staging: Path, final: Path) -> None:
    """Move a complete recording into place, replacing the (checked) old bag."""
    if final.exists():
        shutil.rmtree(final)
    staging.rename(final)
    staging.parent.rmdir()
