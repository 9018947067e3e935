"""The Foxglove layout shipped with the package (``layouts/coop.json``): a 3D panel
with ``scene/markers``, plots of the object error, the internal wrench and arm 2's
tip force, the controller's parameters, the simulator's emergency stop and the
diagnostics.  Import it in the app (Layouts, Import from file) and open a bag or
the live bridge with it."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["layout_file", "load_layout", "LAYOUT_NAME"]

LAYOUT_NAME = "coop.json"


def layout_file(name: str = LAYOUT_NAME) -> Path:
    """Found through the ament index where coop_foxglove is installed (colcon, or a
    venv with AMENT_PREFIX_PATH set), else beside this package's sources (an
    editable install)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = Path(get_package_share_directory("coop_foxglove")) / "layouts" / name
        if path.is_file():
            return path
    except (ImportError, LookupError, OSError):  # not installed, not indexed, no index set
        pass
    return Path(__file__).resolve().parent.parent / "layouts" / name


def load_layout(name: str = LAYOUT_NAME) -> dict[str, Any]:
    return json.loads(layout_file(name).read_text(encoding="utf-8"))
