"""The middleware settings every process of the graph shares (docs/architecture.md,
"Discovery").

Fast DDS announces a new participant a few times at start-up, then every 3 s.  When
the first announcements are lost (about one start in four here), two processes find
each other only at the next periodic one: a recorder started before the simulator
then misses up to 3 s of the run.  The project's profile (``fastdds_profile.xml``)
announces every :data:`ANNOUNCEMENT_PERIOD` s, which bounds that to a fraction of a
second, and the lock-step simulator waits :data:`DISCOVERY_SETTLE` s after a node in
another process appears before it steps.

A reliable writer asks for its readers' acknowledgements (a heartbeat) every 3 s by
default: a simulator ending its run waited that long (up to its 1 s timeout per topic,
then exited unconfirmed) for a recorder in another process to acknowledge its last
messages, and a lost message waited as long for its repair.  The profile's writers
send one every 0.05 s (``heartbeatPeriod``) while they hold unacknowledged messages.

A profile the user chose (``FASTRTPS_DEFAULT_PROFILES_FILE``,
``DEFAULT_FASTRTPS_PROFILES.xml`` in the working directory, ``SKIP_DEFAULT_XML_FILE``)
or another middleware is left alone.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping, Sequence

__all__ = ["PROFILE", "ANNOUNCEMENT_PERIOD", "DISCOVERY_SETTLE", "use_project_profile",
           "participant_of"]

PROFILE = Path(__file__).with_name("fastdds_profile.xml")
#: [s] the profile's ``leaseAnnouncement``
ANNOUNCEMENT_PERIOD = 0.25
#: [s] from a participant's appearance until every running process has matched it:
#: one announcement period, plus the endpoint exchange, with margin for a loaded machine
DISCOVERY_SETTLE = 0.75

_PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"


def use_project_profile(environ: MutableMapping[str, str] = os.environ,
                        cwd: Path | None = None) -> bool:
    """Point Fast DDS at the project's profile unless the user configured it; call it
    before ``rclpy.init``.  Returns whether the profile was applied."""
    if environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        return False
    if _PROFILE_VARIABLE in environ or environ.get("SKIP_DEFAULT_XML_FILE"):
        return False
    if ((cwd or Path.cwd()) / "DEFAULT_FASTRTPS_PROFILES.xml").exists():
        return False
    environ[_PROFILE_VARIABLE] = str(PROFILE)
    return True


def participant_of(endpoint_gid: Sequence[int]) -> bytes:
    """The DDS participant (GUID prefix: the first 12 bytes) an endpoint belongs to."""
    return bytes(endpoint_gid[:12])
