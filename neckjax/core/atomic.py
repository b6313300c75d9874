"""Atomic file output: write to a temporary file in the same folder, then ``os.replace``.

Nothing half-written is ever left under the final name, even if the process is killed. The file gets
the permissions an ordinary ``open(path, "w")`` would give it (``0666`` less the process umask), not
the ``0600`` of the temporary file.

Also here: :func:`check_out_dir` (is ``--out`` usable? checked before any computation) and
:class:`Outputs` (the manifest of what a command wrote, used to remove the stale outputs of an
earlier run of the same command in the same folder).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    """The process umask: from ``/proc/self/status`` on Linux (no side effect), else by setting and
    restoring it (Python has no getter)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path: str | os.PathLike, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_jsonable) + "\n")


def savefig(fig, path: str | os.PathLike, **kwargs) -> None:
    """Save a matplotlib figure atomically (format taken from ``path``'s suffix)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", **kwargs)


def _jsonable(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.ndarray) or hasattr(obj, "__array__"):
        return np.asarray(obj).tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def check_out_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """Check, before computing anything, that ``path`` can be (or is) a writable folder.

    Raises ``ValueError`` naming ``option`` and the path if it is empty, an existing file, lies
    under a file, or its nearest existing folder is not writable (tried with a temporary folder,
    removed at once: permissions alone do not tell for root or on a read-only or pseudo file
    system such as ``/proc``). Leaves nothing behind.
    """
    if not str(path).strip():
        raise ValueError(f"{option}: empty path; expected a folder (existing or new), e.g. "
                         f"{option} out/run1")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{option} {path}: is an existing file; expected a folder (existing or new)")
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise ValueError(f"{option} {path}: {probe} is a file, so no folder can be made under it")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {path}: folder {probe} is not writable (permission denied)")
    try:  # what os.access cannot tell (root, read-only or pseudo file systems): try, leave nothing
        os.rmdir(tempfile.mkdtemp(prefix=".neckjax-probe-", dir=probe))
    except OSError as err:
        raise ValueError(f"{option} {path}: no folder can be made in {probe} "
                         f"({(err.strerror or str(err)).lower()})") from None
    return path


class Outputs:
    """Atomic writer into one output folder that keeps a manifest of the files it wrote.

    ``finish(summary, name)`` removes the files that an earlier run of the *same command* listed in
    its manifest (``summary[name]["outputs"]`` of the previous ``name`` file) and that this run did
    not write, then writes ``summary`` with this run's manifest. Files no manifest lists (the
    user's own, another command's) are never touched.
    """

    def __init__(self, folder: str | os.PathLike, command: str):
        self.folder, self.command, self.files = Path(folder), command, []

    def __truediv__(self, name: str) -> Path:  # ``outputs / "file.csv"``: a recorded path
        return self.path(name)

    def __str__(self) -> str:
        return str(self.folder)

    def path(self, name: str) -> Path:
        """``folder / name``, recorded in the manifest."""
        if name not in self.files:
            self.files.append(name)
        return self.folder / name

    def write_text(self, name: str, text: str) -> None:
        write_text(self.path(name), text)

    def write_json(self, name: str, obj: Any) -> None:
        write_json(self.path(name), obj)

    def savefig(self, fig, name: str, **kwargs) -> None:
        savefig(fig, self.path(name), **kwargs)

    @contextlib.contextmanager
    def atomic(self, name: str) -> Iterator[Path]:
        with atomic_path(self.path(name)) as tmp:
            yield tmp

    def stale(self, name: str) -> list[str]:
        """Files the previous manifest in ``name`` lists that this run has not written."""
        previous = self.folder / name
        try:
            old = json.loads(previous.read_text())["manifest"]
        except (OSError, ValueError, KeyError, TypeError):
            return []
        if not isinstance(old, dict) or old.get("command") != self.command:
            return []
        keep = set(self.files) | {name}
        return [f for f in old.get("files", []) if isinstance(f, str) and f not in keep
                and f == Path(f).name and not f.startswith(".")]

    def finish(self, obj: dict, name: str = "summary.json") -> list[str]:
        """Remove stale outputs, then write ``obj`` (plus ``"manifest"``) to ``name``; return removed."""
        removed = []
        for f in self.stale(name):
            with contextlib.suppress(FileNotFoundError):
                (self.folder / f).unlink()
                removed.append(f)
        self.path(name)
        write_json(self.folder / name, {**obj, "manifest": {"command": self.command,
                                                             "files": list(self.files)}})
        return removed
