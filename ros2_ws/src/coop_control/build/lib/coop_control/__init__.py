"""Joint-space and object-space control laws; controller_node."""
