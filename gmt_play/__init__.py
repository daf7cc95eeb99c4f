"""gmt-play: General Motion Tracking for the Unitree G1, in the browser."""

__version__ = "0.1.0"
