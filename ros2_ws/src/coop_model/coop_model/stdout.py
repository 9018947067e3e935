"""Standard output to a reader that may stop early (``coop_study | head -3``)."""
from __future__ import annotations

import contextlib
import os
import sys
from typing import Iterator

__all__ = ["reader_may_leave"]


@contextlib.contextmanager
def reader_may_leave() -> Iterator[None]:
    """Run the block's printing; a reader that went away (a broken pipe) ends the
    output quietly: what the command did is done, only its report is cut short.
    Standard error goes quiet too where it is the same pipe (``2>&1 | head``)."""
    try:
        yield
        sys.stdout.flush()
    except BrokenPipeError:
        out, err = sys.stdout.fileno(), sys.stderr.fileno()
        same = os.path.sameopenfile(out, err)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, out)
        if same:
            os.dup2(devnull, err)
