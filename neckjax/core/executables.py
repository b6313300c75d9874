"""Compiled executables kept on disk, so that a second process runs the solver without tracing or
compiling it (``jax.experimental.serialize_executable``; loading takes ~25 ms where tracing and a
hit in JAX's persistent cache take seconds).

:func:`call` ``(fun, *args, compiler_options=None, **kwargs)`` runs ``fun`` like
``equinox.filter_jit(fun)`` (array leaves of the arguments are traced, everything else is static)
and keeps the compiled executable

- in this process (a dict), and
- on disk, in ``executables/`` under the compilation cache folder of :mod:`.compile_cache`
  (the user's cache, ``~/.cache/neckjax/jax/executables``), and only there.

The file name is a digest of the **key**: the function (module and qualified name), the tree
structure and static values of the arguments, the shapes and dtypes of the array leaves, the compiler
options, the float64 and equinox error modes, ``XLA_FLAGS``, the versions of Python, jax, jaxlib,
equinox, diffrax, lineax and optimistix, a digest of neckjax's own source files, and the CPU
(platform, device kind, model name and instruction-set flags). The whole key is stored in the file
and compared on loading, so a file whose key differs (another version, another CPU) is never used: a
new one is compiled. A file that cannot be read or loaded is compiled again and replaced, with a
note on stderr. Files are loaded only from that folder, only if owned by the user and not writable
by others (unpickling an executable runs code, so files from elsewhere are never trusted); at most
:data:`MAX_FILES` are kept (least recently used go first).

``fun`` must be a module-level function that depends only on its arguments (a closure or lambda
could change without its name changing, so it is refused); arguments whose static values print as
an object address (``0x...``) cannot be keyed and run through ``equinox.filter_jit`` instead, as does
everything when the cache is off (``NECKJAX_COMPILE_CACHE=0``) or a leaf is a tracer. ``COUNTS``
counts compilations and loads per function (tests).

Equinox's error mode (raise, or NaN under :func:`neckjax.core.errors.lenient_errors`) is read while
tracing, and JAX's trace cache is not keyed on it; ``lenient_errors`` gives its traces a trace
context of their own. Should a NaN-mode program still call back into Python (an inner jitted solve
traced earlier with raising checks, on a JAX where that separation is missing), it is traced
afresh after ``jax.clear_caches()`` (``COUNTS[name]["retraced"]``), so that it holds the checks
its key names and can be written.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import pickle
import re
import sys
import threading
from pathlib import Path

MAGIC = b"neckjax-executable/1\n"
MAX_FILES = 64
#: per function name: {"compiled": n, "loaded": n}, for tests and benchmarks
COUNTS: dict[str, dict[str, int]] = {}
_MEMORY: dict[str, object] = {}
_FALLBACK: dict[object, object] = {}
_ENV: list[str] = []
_LOCK = threading.Lock()
_ADDRESS = re.compile(r"0x[0-9a-fA-F]{6,}")


def folder() -> Path | None:
    """The folder of the executable files (None: the compilation cache is off)."""
    from neckjax.core import compile_cache

    base = compile_cache.enabled_folder()
    if base is None or _platform() != "cpu":  # the kernels' libraries are set up for CPU only
        return None
    return base / "executables"


def _platform() -> str:
    import jax

    return jax.devices()[0].platform


def call(fun, *args, compiler_options: dict | None = None, **kwargs):
    """``fun(*args, **kwargs)`` compiled once per key, kept in memory and on disk (module doc)."""
    import equinox as eqx
    import jax

    leaves = jax.tree_util.tree_leaves((args, kwargs))
    if any(isinstance(x, jax.core.Tracer) for x in leaves):  # inside the caller's jit/vmap/grad
        return _plain(fun)(*args, **kwargs)
    dyn, static = eqx.partition((args, kwargs), eqx.is_array)
    key = signature(fun, dyn, static, compiler_options)
    where = folder()
    if key is None:  # not keyable across processes: in memory only, as equinox.filter_jit would
        s_leaves, s_tree = jax.tree_util.tree_flatten(static)
        mem = (fun, s_tree, tuple(s_leaves), jax.tree_util.tree_structure(dyn),
               tuple((x.shape, str(x.dtype), _weak(x)) for x in jax.tree_util.tree_leaves(dyn)),
               repr(sorted((compiler_options or {}).items())), modes())  # fmt: skip
        try:
            hash(mem)
        except TypeError:
            return _plain(fun)(*args, **kwargs)
        path = None
    else:
        mem = hashlib.sha256(key.encode()).hexdigest()[:32]
        path = None if where is None else where / f"{fun.__name__}-{mem}.bin"
    with _LOCK:
        entry = _MEMORY.get(mem)
        if entry is None:
            if path is None:
                entry = _compile(fun, dyn, static, compiler_options)
            else:
                entry = _load_or_compile(fun, dyn, static, compiler_options, key, path)
            _MEMORY[mem] = entry
    compiled, out_static = entry
    return eqx.combine(compiled(dyn), out_static)


def _plain(fun):
    """``fun`` through ``equinox.filter_jit`` (inside a trace), one wrapper per function."""
    import equinox as eqx

    if fun not in _FALLBACK:
        _FALLBACK[fun] = eqx.filter_jit(fun)
    return _FALLBACK[fun]


def signature(fun, dyn, static, compiler_options) -> str | None:
    """The key text of a call (module doc), or None when it cannot be keyed reliably."""
    import jax

    qual = getattr(fun, "__qualname__", "")
    if "<" in qual or getattr(fun, "__closure__", None):  # lambda, local function, closure
        return None
    static_leaves, static_tree = jax.tree_util.tree_flatten(static)
    dyn_leaves, dyn_tree = jax.tree_util.tree_flatten(dyn)
    parts = [f"function {fun.__module__}.{qual}", f"static tree {static_tree}",
             "static values " + repr(static_leaves), f"array tree {dyn_tree}",
             "arrays " + " ".join(f"{x.dtype}{list(x.shape)}{'w' if _weak(x) else ''}"
                                  for x in dyn_leaves),
             "compiler options " + repr(sorted((compiler_options or {}).items()))]  # fmt: skip
    text = "\n".join(parts)
    if _ADDRESS.search(text):  # an object's address: not the same in the next process
        return None
    return text + "\n" + environment()


def _weak(x) -> bool:
    return bool(getattr(x, "weak_type", False))


def environment() -> str:
    """What else decides the compiled program (module doc)."""
    if not _ENV:  # once per process
        _ENV.append("\n".join([
            "python " + sys.version.split()[0], "versions " + _versions(),
            "neckjax source " + _source_digest(), "cpu " + _cpu(),
            "XLA_FLAGS " + os.environ.get("XLA_FLAGS", ""),
        ]))  # fmt: skip
    return _ENV[0] + "\n" + modes()


def modes() -> str:
    """The process-wide modes read while tracing: float64, equinox's error mode, matmul precision."""
    import jax

    from neckjax.core.errors import equinox_mode

    on_error = equinox_mode()
    return (f"x64 {bool(jax.config.jax_enable_x64)}\nequinox on_error {on_error}\n"
            f"matmul precision {jax.config.jax_default_matmul_precision}")


def _versions() -> str:
    from importlib import metadata

    out = []
    for name in ("jax", "jaxlib", "equinox", "diffrax", "lineax", "optimistix"):
        mod = sys.modules.get(name)
        v = getattr(mod, "__version__", None)
        if v is None:
            try:
                v = metadata.version(name)
            except metadata.PackageNotFoundError:
                v = "-"
        out.append(f"{name}={v}")
    return " ".join(out)


def _source_digest() -> str:
    """sha256 of every ``.py`` file of the neckjax package (names and contents): an edited module
    gives new executables, without waiting for a version number."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def _cpu() -> str:
    import platform

    import jax

    dev = jax.devices()[0]
    model, flags = "", ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                k, _, v = line.partition(":")
                k = k.strip()
                if k == "model name" and not model:
                    model = v.strip()
                elif k in ("flags", "Features") and not flags:
                    flags = hashlib.sha256(v.strip().encode()).hexdigest()[:16]
                if model and flags:
                    break
    except OSError:
        pass
    return f"{platform.machine()} {dev.platform} {dev.device_kind} {model} flags:{flags}"


# ---- compile, load, store --------------------------------------------------------------------
def _compile(fun, dyn, static, compiler_options, fresh=False):
    """Trace and compile ``fun`` on the array part ``dyn``; the output's non-array part is caught
    while tracing. ``fresh``: bypass JAX's persistent cache (:func:`_without_jax_cache`)."""
    import equinox as eqx
    import jax

    from neckjax.core.errors import equinox_mode

    box = []

    def program(d):
        a, k = eqx.combine(d, static)
        out_dyn, out_static = eqx.partition(fun(*a, **k), eqx.is_array)
        box.append(out_static)
        return out_dyn

    program.__name__ = getattr(fun, "__name__", "program")
    lowered = jax.jit(program, compiler_options=compiler_options).lower(dyn)
    if equinox_mode() == "nan" and _has_host_callback(lowered):
        # equinox reads its error mode while tracing, but JAX's trace cache is not keyed on it: a
        # jitted function inside (diffrax's solve, lineax's solves) traced earlier in this process
        # with raising checks hands its jaxpr, host callbacks included, to this NaN-mode trace.
        # The program would then neither match its key nor serialize; trace it afresh once.
        jax.clear_caches()
        c = COUNTS.setdefault(program.__name__, {"compiled": 0, "loaded": 0})
        c["retraced"] = c.get("retraced", 0) + 1
        box.clear()
        lowered = jax.jit(program, compiler_options=compiler_options).lower(dyn)
    with _without_jax_cache() if fresh else contextlib.nullcontext():
        compiled = lowered.compile()
    name = program.__name__
    COUNTS.setdefault(name, {"compiled": 0, "loaded": 0})["compiled"] += 1
    return compiled, box[-1]


def _has_host_callback(lowered) -> bool:
    """The lowered program calls back into Python (jaxlib 0.10 lists the callbacks it keeps alive;
    otherwise the custom call they lower to on CPU is looked for in the program text)."""
    try:
        return bool(lowered._lowering.compile_args["host_callbacks"])
    except (AttributeError, KeyError, TypeError):  # pragma: no cover - another jax layout
        return "python_cpu_callback" in lowered.as_text()


@contextlib.contextmanager
def _without_jax_cache():
    """Compile without JAX's persistent cache: an executable that JAX loaded from its cache
    serializes without its kernels (jaxlib 0.10: "Function ... not found" when the copy runs), so
    what is written here is always compiled afresh. JAX decides once per process whether its cache
    is used (``compilation_cache.is_cache_used``); that answer is set to "no" for this compile."""
    try:
        from jax._src import compilation_cache as cc

        saved = (cc._cache_checked, cc._cache_used)
    except (ImportError, AttributeError):  # pragma: no cover - another jax layout
        yield
        return
    cc._cache_checked, cc._cache_used = True, False
    try:
        yield
    finally:
        cc._cache_checked, cc._cache_used = saved


def _load_or_compile(fun, dyn, static, compiler_options, key, path: Path):
    entry, problem = _load(path, key)
    if entry is None:
        # processes compiling the same key (the workers of a population study) take turns: the
        # first compiles and writes, the others then load its file
        with _file_lock(path):
            if problem is None:
                entry, problem = _load(path, key)
            if entry is None:
                if problem:
                    print(f"neckjax: compiled-executable file {path} {problem}; compiling again",
                          file=sys.stderr)
                compiled, out_static = _compile(fun, dyn, static, compiler_options, fresh=True)
                _store(path, key, compiled, out_static)
                return compiled, out_static
    COUNTS.setdefault(fun.__name__, {"compiled": 0, "loaded": 0})["loaded"] += 1
    return entry


@contextlib.contextmanager
def _file_lock(path: Path):
    """An exclusive ``flock`` on ``PATH.lock`` (none where ``fcntl`` or the folder is missing)."""
    try:
        import fcntl

        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd = os.open(path.with_suffix(".lock"), os.O_RDWR | os.O_CREAT, 0o600)
    except (ImportError, OSError):
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _initialize_lapack() -> None:
    """Give jaxlib's LAPACK kernels their routines (from SciPy). JAX does this while lowering a
    linear-algebra operation; an executable loaded without lowering anything would call through
    null pointers (a segmentation fault)."""
    from jaxlib import lapack

    lapack._lapack.initialize()


def _trusted(path: Path) -> bool:
    """Owned by this user and writable by nobody else (the file and its folder)."""
    try:
        for p in (path, path.parent):
            st = p.stat()
            if st.st_uid != os.getuid() or st.st_mode & 0o022:
                return False
    except (OSError, AttributeError):  # AttributeError: no getuid (Windows): trust the cache dir
        return os.name == "nt"
    return True


def _load(path: Path, key: str):
    """(entry, None) when ``path`` holds the executable of ``key``; (None, why) when it exists but
    cannot be used (why is None for a plain miss, or a file of another key)."""
    if not path.exists():
        return None, None
    if not _trusted(path):
        return None, "is not owned by you or is writable by others (not loaded)"
    try:
        from jax.experimental.serialize_executable import deserialize_and_load

        data = path.read_bytes()
        if not data.startswith(MAGIC):
            return None, "is not a neckjax executable file"
        stored_key, payload, in_tree, out_tree, out_static = _Unpickler(
            io.BytesIO(data[len(MAGIC):])).load()
        if stored_key != key:
            return None, None  # another key under the same digest: stale, rebuilt silently
        if b"lapack_" in payload:
            _initialize_lapack()
        compiled = deserialize_and_load(payload, in_tree, out_tree)
    except Exception as err:  # noqa: BLE001 - any damage means: compile again
        return None, f"cannot be loaded ({type(err).__name__}: {str(err)[:200]})"
    try:
        os.utime(path)  # least recently used goes first (_prune)
    except OSError:
        pass
    return (compiled, out_static), None


def _store(path: Path, key: str, compiled, out_static) -> None:
    """Write the executable atomically; a failure to write is no error (the cache is optional)."""
    from jax.experimental.serialize_executable import serialize

    from neckjax.core.atomic import atomic_path

    try:
        payload, in_tree, out_tree = serialize(compiled)
        buf = io.BytesIO()
        _Pickler(buf).dump((key, payload, in_tree, out_tree, out_static))
        data = MAGIC + buf.getvalue()
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)
        os.chmod(path, 0o600)
        _prune(path.parent)
    except Exception:  # noqa: BLE001 - e.g. a host callback (not picklable): kept in memory only
        pass


def _sentinels() -> dict:
    """Singletons in tree structures that must come back as the same object (equinox marks the
    absent wrapper fields of a Module with one; a copy would not be recognised)."""
    try:
        from equinox._module._flatten import MISSING
    except ImportError:  # pragma: no cover - layout of another equinox version
        return {}
    return {"equinox.MISSING": MISSING}


class _Pickler(pickle.Pickler):
    def persistent_id(self, obj):
        for name, sentinel in _sentinels().items():
            if obj is sentinel:
                return name
        return None


class _Unpickler(pickle.Unpickler):
    def persistent_load(self, pid):
        try:
            return _sentinels()[pid]
        except KeyError:
            raise pickle.UnpicklingError(f"unknown object {pid!r}") from None


def _prune(where: Path) -> None:
    files = sorted(where.glob("*.bin"), key=lambda p: p.stat().st_mtime, reverse=True)
    for p in files[MAX_FILES:]:
        for q in (p, p.with_suffix(".lock")):
            try:
                q.unlink()
            except OSError:
                pass


def clear_memory() -> None:
    """Forget the executables held in this process (tests: the next call reads the disk)."""
    _MEMORY.clear()
    _ENV.clear()
