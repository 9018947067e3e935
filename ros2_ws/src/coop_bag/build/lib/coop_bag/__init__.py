"""Record, replay and analyse rosbag2-compatible MCAP bags of the cooperative graph."""
