"""The package layout (docs/architecture.md), checked on the source text (ast, no imports, fast):

(a) the top of ``neckjax/`` holds only ``__init__.py`` and ``__main__.py``;
(b) every import inside the package goes to its own layer or a lower one, and the packages import
    each other without cycles;
(c) no module is over :data:`MAX_LINES` lines (except :data:`OVERSIZED`, to be split);
(d) no module uses another module's private (leading-underscore) name;
and the old module paths still import, warn once naming the new place, and are the new module.
"""

from __future__ import annotations

import ast
import importlib
import sys
import warnings
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "neckjax"

#: package (first folder under neckjax/) -> layer; a module may import its own layer or below.
#: "" is the top level (neckjax/__init__.py, __main__.py): the public face, above everything.
LAYERS = {
    "core": 0, "model": 0, "frustum": 0,
    "metrics": 1, "figures": 1, "solvers": 1,
    "simulation": 2,
    "io": 3,
    "experiments": 4, "studies": 4, "design": 4,
    "fit": 5,
    "cli": 6,
    "": 7,
}
#: (module, private name it may use) exceptions: none
PRIVATE_ALLOWED: set[tuple[str, str]] = set()
MAX_LINES = 500
#: modules allowed over MAX_LINES until they are split (this list only shrinks)
OVERSIZED: set[str] = set()


def modules(root: Path = PKG) -> dict[str, Path]:
    """Dotted module name -> file, for every .py file of the package under ``root``."""
    out = {}
    for f in sorted(root.rglob("*.py")):
        parts = f.relative_to(root.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def package_of(module: str) -> str:
    """``neckjax.metrics.rating`` -> ``metrics``; a top-level module -> ``""``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and (PKG / parts[1]).is_dir()) else ""


def _absolute(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    """The absolute module an ``ImportFrom`` names (resolving ``from . import x``)."""
    if not node.level:
        return node.module or ""
    base = module.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _neckjax_imports(module: str, tree: ast.AST, is_package: bool):
    """(line, target module, imported name or None for ``import target``, alias) for every
    neckjax import in ``tree``, lazy imports inside functions included."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "neckjax":
                    yield node.lineno, a.name, None, a.asname
        elif isinstance(node, ast.ImportFrom):
            target = _absolute(module, node, is_package)
            if target.split(".")[0] == "neckjax":
                for a in node.names:
                    yield node.lineno, target, a.name, a.asname


def imports(module: str, file: Path, known: dict[str, Path]):
    """(line, imported neckjax module, imported name or None) for every import in ``file``, lazy
    imports inside functions included; ``from pkg import sub`` counts as importing ``pkg.sub``."""
    tree = ast.parse(file.read_text(encoding="utf-8"), str(file))
    for line, target, name, _ in _neckjax_imports(module, tree, file.name == "__init__.py"):
        if name is not None and f"{target}.{name}" in known:
            yield line, f"{target}.{name}", None
        else:
            yield line, target, name


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_uses(module: str, file: Path, known: dict[str, Path]):
    """(line, text) for each use of another neckjax module's private name in ``file``: an import of
    ``_name`` from it (or of a private module), or ``alias._name`` on a name bound to it."""
    tree = ast.parse(file.read_text(encoding="utf-8"), str(file))
    bound: dict[str, str] = {}  # local name -> neckjax module it refers to
    found = []
    for line, target, name, asname in _neckjax_imports(module, tree, file.name == "__init__.py"):
        private_path = any(_is_private(p) for p in target.split("."))
        if name is None:
            bound[asname or "neckjax"] = target if asname else "neckjax"
            if private_path and target != module:
                found.append((line, f"import {target}"))
            continue
        sub = f"{target}.{name}"
        if sub in known:
            bound[asname or name] = sub
        if (target != module or sub in known) and (_is_private(name) or private_path):
            found.append((line, f"from {target} import {name}"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _is_private(node.attr):
            chain, v = [node.attr], node.value
            while isinstance(v, ast.Attribute):
                chain.append(v.attr)
                v = v.value
            if isinstance(v, ast.Name) and v.id in bound:
                owner = ".".join([bound[v.id]] + chain[:0:-1])
                if owner != module:
                    found.append((node.lineno, f"{v.id}.{'.'.join(reversed(chain))}"))
    return found


KNOWN = modules()


def test_top_level_holds_only_the_public_face():
    top = sorted(f.name for f in PKG.glob("*.py"))
    assert top == ["__init__.py", "__main__.py"], (
        f"neckjax/ top-level modules {top}: move them into a package of the layer table")
    for d in PKG.iterdir():
        if d.is_dir() and (d / "__init__.py").exists():
            assert d.name in LAYERS, f"neckjax/{d.name}/ is not in the layer table of tests/test_layout.py"


def test_no_upward_import():
    bad = []
    for module, file in KNOWN.items():
        here = package_of(module)
        for line, target, _ in imports(module, file, KNOWN):
            there = package_of(target) if target != "neckjax" else ""
            if LAYERS[there] > LAYERS[here]:
                bad.append(f"{file.relative_to(PKG.parent)}:{line}: {module} (layer {LAYERS[here]}) "
                           f"imports {target} (layer {LAYERS[there]})")
    assert not bad, "upward imports:\n" + "\n".join(bad)


def _package_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {p: set() for p in LAYERS}
    for module, file in KNOWN.items():
        here = package_of(module)
        for _, target, _ in imports(module, file, KNOWN):
            there = package_of(target) if target != "neckjax" else ""
            if there != here:
                graph[here].add(there)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path [a, b, ..., a], or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (c := visit(m)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_no_import_cycle_between_packages():
    cycle = find_cycle(_package_graph())
    assert cycle is None, "import cycle between packages: " + " -> ".join(p or "neckjax" for p in cycle)


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_module_over_the_line_limit():
    long = {}
    for file in KNOWN.values():
        rel = file.relative_to(PKG).as_posix()
        n = len(file.read_text(encoding="utf-8").splitlines())
        if n > MAX_LINES and rel not in OVERSIZED:
            long[rel] = n
    assert not long, f"modules over {MAX_LINES} lines (split them along their seams): {long}"
    for rel in OVERSIZED:  # the allow-list names only modules that exist and are still too long
        f = PKG / rel
        assert f.is_file() and len(f.read_text(encoding="utf-8").splitlines()) > MAX_LINES, (
            f"neckjax/{rel} is gone or within {MAX_LINES} lines: remove it from OVERSIZED")


def test_no_private_name_across_modules():
    bad = [f"{file.relative_to(PKG.parent)}:{line}: {text}"
           for module, file in KNOWN.items() for line, text in private_uses(module, file, KNOWN)
           if (module, text) not in PRIVATE_ALLOWED]
    assert not bad, "private names used across modules (give them a public name):\n" + "\n".join(bad)


def test_the_checks_catch_violations(tmp_path):
    """Each check fails on a planted violation (a package under tmp_path with the same layout)."""
    root = tmp_path / "neckjax"
    for pkg in ("core", "metrics", "cli"):
        (root / pkg).mkdir(parents=True)
        (root / pkg / "__init__.py").write_text("")
    (root / "__init__.py").write_text("")
    (root / "core" / "low.py").write_text(
        "from neckjax.metrics import rating\n"                    # upward (core -> metrics)
        "from neckjax.metrics.rating import _soft\n"              # private name
        "import neckjax.metrics.rating as r\nx = r._table\n")     # private attribute
    (root / "metrics" / "rating.py").write_text("def _soft(): pass\n_table = 1\n"
                                                "from neckjax.core import low\n")
    known = modules(root)
    assert set(known) >= {"neckjax.core.low", "neckjax.metrics.rating"}
    ups = [t for _, t, _ in imports("neckjax.core.low", known["neckjax.core.low"], known)]
    assert "neckjax.metrics.rating" in ups and LAYERS["metrics"] > LAYERS["core"]
    texts = [t for _, t in private_uses("neckjax.core.low", known["neckjax.core.low"], known)]
    assert texts == ["from neckjax.metrics.rating import _soft", "r._table"]
    assert private_uses("neckjax.metrics.rating", known["neckjax.metrics.rating"], known) == []
    graph = {"core": {"metrics"}, "metrics": {"core"}}
    assert find_cycle(graph) == ["core", "metrics", "core"]


# ---- deprecation shims for the old module paths ----------------------------------------------

import neckjax  # noqa: E402
from neckjax.core.deprecation import FORWARDED, MOVED, message, new_name  # noqa: E402

#: old path -> new path, the old modules of the package before the layout (and a command module)
OLD_PATHS = dict(MOVED, **{"neckjax.commands.fit": "neckjax.cli.commands.fit"})


def _forget(name):
    for k in [k for k in sys.modules if k == name or k.startswith(name + ".")]:
        del sys.modules[k]
    parent, _, child = name.rpartition(".")
    if parent in sys.modules and child in vars(sys.modules[parent]):
        delattr(sys.modules[parent], child)


@pytest.mark.parametrize("old", sorted(OLD_PATHS))
def test_old_path_imports_warns_once_and_is_the_new_module(old):
    new = OLD_PATHS[old]
    assert new_name(old) == new
    _forget(old)
    if old.startswith("neckjax.commands."):
        _forget("neckjax.commands")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mod = importlib.import_module(old)
    ours = [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)
            and str(w.message) == message(old, new)]
    assert ours == [message(old, new)], [str(w.message) for w in caught]
    assert mod is importlib.import_module(new)
    assert mod.__name__ == new and sys.modules[old] is mod
    with warnings.catch_warnings(record=True) as again:
        warnings.simplefilter("always")
        assert importlib.import_module(old) is mod
    assert not [w for w in again if issubclass(w.category, DeprecationWarning)], "warned twice"


def test_old_import_statements_work():
    _forget("neckjax.rating")
    with pytest.warns(DeprecationWarning, match=r"neckjax\.rating moved to neckjax\.metrics\.rating"):
        from neckjax.rating import iso18571
    from neckjax.metrics.rating import iso18571 as new
    assert iso18571 is new
    _forget("neckjax.peaks")
    with pytest.warns(DeprecationWarning, match=r"neckjax\.peaks moved to neckjax\.metrics\.peaks"):
        peaks = neckjax.peaks  # attribute of the package, as after `import neckjax`
    assert peaks is importlib.import_module("neckjax.metrics.peaks")
    with pytest.raises(AttributeError, match="no attribute 'no_such_module'"):
        neckjax.no_such_module  # noqa: B018
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("neckjax.no_such_module")


@pytest.mark.parametrize("package,name", [("neckjax.experiments", "nbdl15g_subject_pulses"),
                                          ("neckjax.cli", "positive_int")])
def test_old_module_turned_package_forwards_its_names(package, name):
    pkg = importlib.import_module(package)
    vars(pkg).pop(name, None)
    new = FORWARDED[package]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value = getattr(pkg, name)
        getattr(pkg, name)
    assert [str(w.message) for w in caught] == [message(f"{package}.{name}", f"{new}.{name}")]
    assert value is getattr(importlib.import_module(new), name)
    with pytest.raises(AttributeError):
        getattr(pkg, "no_such_name")


def test_names_moved_between_modules_still_resolve():
    import neckjax.simulation.cases as cases
    import neckjax.simulation.pulse as pulse

    vars(pulse).pop("builtin", None)
    with pytest.warns(DeprecationWarning, match=r"neckjax\.simulation\.pulse\.builtin moved to "
                                                r"neckjax\.simulation\.cases\.builtin"):
        from neckjax.simulation.pulse import builtin
    assert builtin is cases.builtin
    with pytest.raises(AttributeError):
        pulse.no_such_name  # noqa: B018
