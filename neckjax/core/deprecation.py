"""Old module paths keep working for one release, with a DeprecationWarning naming the new place.

The package was reorganised into layers (see ``docs/architecture.md``). Instead of one stub file
per old module, :class:`MovedModuleFinder` sits on ``sys.meta_path`` and answers imports of the old
names in :data:`MOVED`: it imports the new module, warns once (the import system caches the answer
in ``sys.modules``) and hands back the *same* module object, so ``import neckjax.rating as r``,
``from neckjax.rating import iso18571`` and ``neckjax.rating`` (attribute of the package, through
:func:`package_getattr`) all reach :mod:`neckjax.metrics.rating`.

Two old names are now packages themselves (``neckjax.experiments``, ``neckjax.cli``): the import
system finds those packages before any finder, so their ``__init__`` forwards the names of the old
module (``from neckjax.experiments import nbdl15g_subject_pulses``) through
:func:`forward_attributes`, with the same warning. Names that moved from one module to another
(the built-in cases, from ``simulation.pulse`` to ``simulation.cases``) go the same way
(:func:`forward_names`).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings
from types import ModuleType

#: old module path -> new module path; an old package maps its submodules too
#: (``neckjax.commands.fit`` -> ``neckjax.cli.commands.fit``)
MOVED: dict[str, str] = {
    "neckjax._atomic": "neckjax.core.atomic",
    "neckjax._config": "neckjax.core.resources",
    "neckjax._eqx_errors": "neckjax.core.errors",
    "neckjax.compile_cache": "neckjax.core.compile_cache",
    "neckjax.injury": "neckjax.metrics.injury",
    "neckjax.rating": "neckjax.metrics.rating",
    "neckjax.peaks": "neckjax.metrics.peaks",
    "neckjax.plots": "neckjax.figures.plots",
    "neckjax.pulse": "neckjax.simulation.pulse",
    "neckjax.solve": "neckjax.simulation.simulate",
    "neckjax._run": "neckjax.simulation.records",
    "neckjax.signal": "neckjax.experiments.signal",
    "neckjax.corridor": "neckjax.experiments.corridor",
    "neckjax.experiment_file": "neckjax.experiments.files",
    "neckjax.population": "neckjax.studies.population",
    "neckjax.sensitivity": "neckjax.studies.sensitivity",
    "neckjax.commands": "neckjax.cli.commands",
    "neckjax.io._units": "neckjax.io.units",
}

#: old modules whose name is now a package: package -> the module that holds the old contents
FORWARDED: dict[str, str] = {
    "neckjax.experiments": "neckjax.experiments.catalog",
    "neckjax.cli": "neckjax.cli.main",
}


def message(old: str, new: str) -> str:
    """The warning text for an old path ``old`` now at ``new``."""
    return f"{old} moved to {new}; the old path goes in the next release"


def new_name(old: str) -> str | None:
    """The new module path of an old one (also a submodule of a moved package), else None."""
    if old in MOVED:
        return MOVED[old]
    head, _, tail = old.rpartition(".")
    while head:
        if head in MOVED:
            return MOVED[head] + old[len(head):]
        head, _, _ = head.rpartition(".")
    return None


def _stacklevel() -> int:
    """``stacklevel`` for a warning raised in :meth:`_MovedLoader.exec_module` that points at the
    user's ``import`` line (so it shows there under the default filters). :func:`warnings.warn`
    does not count the frames of ``importlib._bootstrap``; this skips those, this module and
    ``importlib.import_module``."""
    frame, level = sys._getframe(2), 1  # the caller of exec_module
    while frame is not None:
        name = frame.f_code.co_filename
        internal = "importlib" in name and "_bootstrap" in name
        if not internal:
            level += 1
            if name != __file__ and name != importlib.__file__:
                return level
        frame = frame.f_back
    return level


class _MovedLoader(importlib.abc.Loader):
    """Loads an old path by importing the new module and putting it in ``sys.modules``."""

    def __init__(self, old: str, new: str):
        self.old, self.new = old, new

    def create_module(self, spec):
        return None  # a throwaway module; exec_module replaces it in sys.modules

    def exec_module(self, module: ModuleType) -> None:
        target = importlib.import_module(self.new)
        warnings.warn(message(self.old, self.new), DeprecationWarning, stacklevel=_stacklevel())
        sys.modules[self.old] = target  # the import statement returns this entry, not `module`


class MovedModuleFinder(importlib.abc.MetaPathFinder):
    """``sys.meta_path`` finder for the old module paths of :data:`MOVED`."""

    def find_spec(self, fullname, path=None, target=None):
        if not fullname.startswith("neckjax."):
            return None
        new = new_name(fullname)
        if new is None:
            return None
        return importlib.util.spec_from_loader(fullname, _MovedLoader(fullname, new))


def install() -> None:
    """Put one :class:`MovedModuleFinder` first on ``sys.meta_path`` (idempotent). First: the
    path finder would otherwise load ``neckjax.commands.fit`` from the moved package's folder as a
    second copy of ``neckjax.cli.commands.fit`` under the old name."""
    if not any(isinstance(f, MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, MovedModuleFinder())


def package_getattr(package: str):
    """A module ``__getattr__`` for ``package`` that resolves an old submodule name used as an
    attribute (``neckjax.rating`` after ``import neckjax``) through the finder, with its warning."""

    def __getattr__(name: str):
        old = f"{package}.{name}"
        if new_name(old) is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return importlib.import_module(old)

    return __getattr__


def forward_names(module: str, new: str, names=None):
    """A module ``__getattr__`` for ``module``: the ``names`` that moved to module ``new`` (all of
    its names when None) are fetched from there, with a DeprecationWarning, once per name."""

    def __getattr__(name: str):
        # a submodule of a package (neckjax.cli.main) is not an old name: the import system loads
        # it after this AttributeError
        if not name.startswith("__") and (names is None or name in names) and not (
                "__path__" in vars(sys.modules[module])
                and importlib.util.find_spec(f"{module}.{name}") is not None):
            target = importlib.import_module(new)
            if hasattr(target, name):
                warnings.warn(message(f"{module}.{name}", f"{new}.{name}"), DeprecationWarning,
                              stacklevel=2)
                value = getattr(target, name)
                setattr(sys.modules[module], name, value)  # warn once: later lookups find it
                return value
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__


def forward_attributes(package: str):
    """A module ``__getattr__`` for ``package`` (an old module that became a package): names of
    the old module are fetched from its new place :data:`FORWARDED` ``[package]``, with a warning."""
    return forward_names(package, FORWARDED[package])
