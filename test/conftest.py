"""Test-wide settings: ROS 2 discovery stays on this host (no DDS traffic off loopback),
whether the suite runs through .ci/run or pytest directly."""
import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
