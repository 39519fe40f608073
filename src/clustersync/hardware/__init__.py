"""Hardware adapters: the ROS 2 bridge over DDS (Cyclone DDS from PyPI, no ROS install),
virtual robots, and rosbag2 (MCAP) logging.

Every DDS participant the package creates uses the loopback-only configuration unless the
user names a network interface (``--interface``).

Layer: hardware, a sibling of the outputs (io, plotting, render, report, gainmap, sweep):
neither imports the other. It may import the core math, the scenario package, the engine
(the virtual robots and the bag replay call its stage kernels), the batch lowering and the
results; never the CLI (``clustersync.cli.bridge`` and ``clustersync.cli.bag`` hold the
commands).
"""
