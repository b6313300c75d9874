"""The ``neckjax`` command line: :mod:`.main` parses and dispatches to :mod:`.commands`."""

from neckjax.core.deprecation import forward_attributes as _forward_attributes

# ``neckjax.cli`` was the front-end module: its helpers (positive_int, ...) still resolve here, with
# a warning; ``neckjax.cli.main`` is now that module (entry point ``neckjax.cli.main:main``)
__getattr__ = _forward_attributes("neckjax.cli")
