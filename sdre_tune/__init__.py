"""sdre-tune: the command line and the pieces that sit above every layer (plots, reports)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("sdre-tune")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"
