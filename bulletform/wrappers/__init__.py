"""Gymnasium wrappers around the formation environments."""

from bulletform.wrappers.rosbag import RecordRosbag

__all__ = ["RecordRosbag"]
