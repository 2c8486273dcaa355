"""hannes-imitation: teach a prosthetic hand to grasp by imitation."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("hannes-imitation")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"
