"""The signals that end a command cleanly, as Ctrl-C does: SIGINT (Ctrl-C), SIGTERM (a
runner, ``kill``, the system's shutdown) and SIGHUP (the terminal it runs in closed)."""
from __future__ import annotations

import signal

__all__ = ["STOP_SIGNALS"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
