"""The bridge's settings, validated (ROS-free): the ``coop_foxglove`` section of
:mod:`coop_model.schema`, plus the rules a table cannot say (a non-loopback host
needs ``allow_remote``; the parameter nodes must be node names)."""
from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass
from typing import Any, Mapping

from coop_model import schema
from coop_model.parameters import ParameterError

__all__ = ["SECTION", "BridgeConfig", "is_loopback", "node_names"]

#: the bridge's section of the parameter table, and its node name
SECTION = "coop_foxglove"

_NODE_NAME = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and every loopback address (127.0.0.0/8, ::1)."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip().strip("[]")).is_loopback
    except ValueError:
        return False


def node_names(text: str) -> tuple[str, ...]:
    """The fully qualified names of a comma-separated list (``coop_controller`` ->
    ``/coop_controller``), or a ParameterError naming a bad one."""
    names = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        if not _NODE_NAME.match(part):
            raise ParameterError(f"parameter 'parameter_nodes': {part!r} is not a node name "
                                 f"(letters, digits and _, optionally /namespace/name)")
        full = part if part.startswith("/") else "/" + part
        if full not in names:
            names.append(full)
    return tuple(names)


@dataclass(frozen=True)
class BridgeConfig:
    """What the bridge serves, where (see the ``coop_foxglove`` section of
    docs/parameters.md)."""

    host: str = "127.0.0.1"
    port: int = 8765
    allow_remote: bool = False
    sim_time: bool = True
    parameter_nodes: tuple[str, ...] = ("/coop_controller",)
    relay_period: float = 0.02
    max_rate: float = 0.0

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any], source: str = "") -> "BridgeConfig":
        """The settings from the section's values (missing ones take their defaults);
        a ParameterError names the first bad one."""
        checked = {**schema.defaults(SECTION), **schema.validate(SECTION, values, source, complete=False)}
        host = checked["host"].strip()
        if not host:
            raise ParameterError("parameter 'host' must not be empty (the default is 127.0.0.1)")
        if not is_loopback(host) and not checked["allow_remote"]:
            raise ParameterError(
                f"parameter 'host' is {host!r}, not a loopback address: the bridge would open the "
                f"graph's topics, parameters and services to the network; set allow_remote:=true "
                f"to allow it, or keep host:=127.0.0.1")
        return cls(host=host, port=checked["port"], allow_remote=checked["allow_remote"],
                   sim_time=checked["sim_time"], parameter_nodes=node_names(checked["parameter_nodes"]),
                   relay_period=checked["relay_period"], max_rate=checked["max_rate"])

    def url(self, port: int | None = None) -> str:
        """``ws://host:port`` (``port``: the one actually bound, when 0 was asked)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port if port is None else port}"
