"""pzh: lumped-parameter models of piezohydraulic actuators (after Nasser, 2000)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pzh")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+source"

__all__ = ["__version__"]
