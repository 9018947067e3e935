"""The joints of both arms, named as on the graph's topics."""
from __future__ import annotations

__all__ = ["JOINT_NAMES"]

#: the joints of both arms, in the order of joint_states and effort_commands
JOINT_NAMES = tuple(f"arm{j}_joint{k}" for j in (1, 2) for k in (1, 2, 3))
