"""Robust adaptive control of manipulators for ROS 2 Jazzy."""

__version__ = '0.1.0'
