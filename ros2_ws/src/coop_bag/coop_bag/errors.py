"""The one exception the bag tools raise for expected failures (bad paths, foreign or
truncated files, full disks): the CLI prints its message, without a traceback."""
from __future__ import annotations

__all__ = ["BagError"]


class BagError(Exception):
    """An expected failure of a bag operation; the message names the file concerned."""
