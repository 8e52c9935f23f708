"""Results on disk: an append-only episode journal that survives SIGKILL, and atomic files.

The journal ``episodes.jsonl`` holds one JSON object per finished episode, one per line,
written only by the study's driver process and flushed line by line. A process killed
mid-write can leave at most one torn last line; :meth:`Journal.open` detects it (no final
newline, or a last line that does not parse), truncates the file back to the last complete
line and says so. Rows are keyed by (run hash, episode seed, repeat), so a resumed study
computes exactly the episodes that have no row yet and never writes a key twice.

Every other file (consolidated CSV, resolved config, tables, figures, trajectories) is
written to a temporary file in the same directory and moved into place with
``os.replace``, which is atomic on POSIX: a reader sees the old file or the new one.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["Journal", "atomic_write", "atomic_write_bytes", "atomic_write_text",
           "git_revision", "package_versions"]


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w") -> Iterator[io.IOBase]:
    """Open a temporary sibling of ``path`` for writing; move it into place on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | Path, text: str) -> None:
    with atomic_write(path, "w") as f:
        f.write(text)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_write(path, "wb") as f:
        f.write(data)


class Journal:
    """Append-only JSON-lines file of finished episodes (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.records: list[dict[str, Any]] = []
        self.dropped_torn = 0
        self._file = None

    @staticmethod
    def key(record: dict[str, Any]) -> tuple[str, int, int]:
        return (record["run_hash"], int(record["seed"]), int(record.get("repeat", 0)))

    def open(self) -> Journal:
        """Read every complete record, drop a torn tail, and open for appending."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        data = self.path.read_bytes() if self.path.exists() else b""
        good = data.rfind(b"\n") + 1  # everything after the last newline is torn
        lines = data[:good].splitlines()
        # The last newline-terminated line can only be torn if a crash hit between its
        # bytes and a later flush; a line that does not parse is dropped too (and so are
        # any lines after it, which cannot exist in an append-only file written in order).
        records = []
        for i, line in enumerate(lines):
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                good = sum(len(x) + 1 for x in lines[:i])
                break
        self.dropped_torn = int(len(data) > good)
        if len(data) > good:
            with open(self.path, "r+b") as f:
                f.truncate(good)
        seen: dict[tuple, dict] = {}
        for r in records:
            seen.setdefault(self.key(r), r)
        self.records = list(seen.values())
        self._file = open(self.path, "a", encoding="utf-8")
        return self

    def done(self) -> set[tuple[str, int, int]]:
        return {self.key(r) for r in self.records}

    def append(self, record: dict[str, Any]) -> None:
        line = json.dumps(record, allow_nan=True, separators=(",", ":")) + "\n"
        self._file.write(line)
        self._file.flush()
        self.records.append(record)

    def close(self) -> None:
        if self._file is not None:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            self._file = None

    def __enter__(self) -> Journal:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()


def git_revision(root: str | Path | None = None) -> dict[str, Any]:
    """``{"commit": sha, "dirty": bool}`` of the repository holding this package."""
    root = Path(root) if root is not None else Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=10, check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                cwd=root, capture_output=True, text=True, timeout=10,
                                check=True).stdout
        return {"commit": sha, "dirty": bool(status.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"commit": "unknown", "dirty": None}


def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("safenav", "numpy", "scipy", "pandas", "gymnasium", "torch", "casadi",
                 "cvxpy", "clarabel", "ray"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    import platform

    out["python"] = platform.python_version()
    return out
