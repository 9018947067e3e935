"""Closed-loop inverse kinematics on absolute and relative variables; ik_node."""
