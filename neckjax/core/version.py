"""The installed version of neckjax (``neckjax.__version__``), recorded in every result file."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("neckjax")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
