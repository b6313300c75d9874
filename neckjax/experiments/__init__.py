"""Experiments: the experiment-file reader (:mod:`.files`), the named catalog (:mod:`.catalog`),
corridors (:mod:`.corridor`) and signal conditioning (:mod:`.signal`)."""

from neckjax.core.deprecation import forward_attributes as _forward_attributes

# ``neckjax.experiments`` was the catalog module: its names still resolve here, with a warning
__getattr__ = _forward_attributes("neckjax.experiments")
