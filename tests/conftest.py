"""Test-session isolation: every pytest run gets its own ROS 2 domain on localhost only,
set before any test imports rclpy (architecture.md, Environment)."""
import os
import random

os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 100)))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
