"""Closed-chain dynamics of two arms grasping a disk; sim_node."""
