"""The shipped parameter file, ``config/case_study.yaml`` of this package.

Generated from :mod:`coop_model.schema` (the nodes take their defaults from the
schema itself, not from this file); it is what a user copies and edits, and what
``--params-file`` examples use.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["parameter_file"]


def parameter_file() -> Path:
    """Found through the ament index where coop_bringup is installed (colcon, or a
    venv with AMENT_PREFIX_PATH set), else beside this package's sources (an
    editable install)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory("coop_bringup")) / "config" / "case_study.yaml"
    except (ImportError, LookupError, OSError):  # not installed, not indexed, no index set
        pass
    return Path(__file__).resolve().parent.parent / "config" / "case_study.yaml"
