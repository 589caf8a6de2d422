"""gcs-bearing: bearing-only formation coordination of PX4/MAVLink drone teams."""

__version__ = "0.1.0"
