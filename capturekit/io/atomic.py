"""Artifacts appear whole or not at all: write to a temporary name, rename when complete."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

from capturekit.errors import RunFolderError


def ensure_run_folder(run_dir: Path) -> Path:
    """Create ``run_dir`` if needed and prove it writable; one clear error otherwise."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / f".write-probe-{uuid.uuid4().hex}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise RunFolderError(
            f"{run_dir}: run folder is not writable ({exc.strerror or exc})"
        ) from None
    return run_dir


@contextlib.contextmanager
def atomic_path(final: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``final`` (file or folder); on success it replaces
    ``final`` in one rename, on failure it is removed and ``final`` is left as it was."""
    tmp = final.with_name(f".{final.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        yield tmp
    except BaseException:
        _remove(tmp)
        raise
    if tmp.is_dir():
        # A folder cannot replace a folder in one rename: move the old one aside first,
        # so that at every instant one complete version exists.
        old = final.with_name(f".{final.name}.old-{uuid.uuid4().hex[:8]}")
        if final.exists():
            os.replace(final, old)
        os.replace(tmp, final)
        _remove(old)
    else:
        os.replace(tmp, final)


_STAGING = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-[0-9a-f]{8}$")


def recover_interrupted(folder: Path) -> list[Path]:
    """Undo what a killed writer left in ``folder`` (and its subfolders): temporary
    ``.NAME.tmp-*`` files and folders are removed; a ``.NAME.old-*`` folder, moved aside
    just before its replacement was renamed in, is put back if ``NAME`` is missing and
    removed otherwise. Returns the paths handled. Only safe while nothing else writes there."""
    handled: list[Path] = []
    if not folder.is_dir():
        return handled
    for root, dirs, files in os.walk(folder):
        for name in [*dirs, *files]:
            m = _STAGING.match(name)
            if m is None:
                continue
            path = Path(root) / name
            final = path.with_name(m["name"])
            if m["kind"] == "old" and not final.exists():
                os.replace(path, final)
            else:
                _remove(path)
            handled.append(path)
        dirs[:] = [d for d in dirs if _STAGING.match(d) is None]
    return handled


def atomic_write_bytes(final: Path, data: bytes) -> None:
    """Write ``data`` to ``final`` atomically (fsynced before the rename)."""
    with atomic_path(final) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def _remove(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
