"""cadret: weakly-supervised CAD retrieval for 3D scans (command-line entry point)."""

__version__ = "0.1.0"
