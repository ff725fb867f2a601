"""Unit constants shared by every layer (SI; ROS stamps count nanoseconds)."""

NS_PER_S = 1_000_000_000  # nanoseconds per second
