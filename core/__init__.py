"""granrom.core: physics, coarse-graining, datasets and the reduced-order model.

core never imports granrom.server or granrom.clients.
"""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("granrom")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
