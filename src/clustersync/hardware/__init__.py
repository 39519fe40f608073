"""Hardware adapters: the ROS 2 bridge over DDS (Cyclone DDS from PyPI, no ROS install),
virtual robots, and rosbag2 (MCAP) logging.

Every DDS participant the package creates uses the loopback-only configuration unless the
user names a network interface (``--interface``).
"""
