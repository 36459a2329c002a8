"""cadret: weakly-supervised CAD retrieval for 3D scans (CLI, shared file utilities)."""

__version__ = "0.1.0"
