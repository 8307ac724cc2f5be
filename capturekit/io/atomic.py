"""Artifacts appear whole or not at all, and a stage's outputs appear together.

Single files and folders are written to a temporary name and renamed when complete
(``atomic_path``). A stage writes all its outputs into a staging folder of the run folder
(``Staging``) and commits them with its manifest entry in one recoverable step
(``Staging.commit``): the new manifest is written into the staging folder's journal first,
then the outputs are renamed into place and the manifest replaced. Recovery
(``recover_run_folder``, called by every stage through ``ensure_run_folder``) finishes a
commit whose journal exists and removes a staging folder without one, so after any kill
every artifact matches the manifest. Temporary names carry the writer's process id, so
recovery leaves alone what a live writer is still writing.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import os
import re
import shutil
import signal
import time
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from capturekit.errors import RunFolderError

log = logging.getLogger(__name__)

FAULT_ENV = "CAPTUREKIT_KILL_AT"
"""Fault injection for the tests: ``STAGE:POINT`` (e.g. ``measure:journal``) makes the
process SIGKILL itself at that commit point (``commit_points``)."""

_JOURNAL = "journal.json"
_OUT = "out"
_TRASH = "trash"
_STAGING = re.compile(r"^\.staging-(?P<stage>[\w-]+?)-(?P<pid>\d+)-[0-9a-f]{8}$")
_TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-(?:(?P<pid>\d+)-)?[0-9a-f]{8}$")


def fault_point(stage: str, point: str) -> None:
    """SIGKILL this process if ``CAPTUREKIT_KILL_AT`` names ``stage:point`` (tests only)."""
    if os.environ.get(FAULT_ENV) == f"{stage}:{point}":
        os.kill(os.getpid(), signal.SIGKILL)


HANG_ENV = "CAPTUREKIT_HANG_AT"
"""Fault injection for the tests: ``STAGE:POINT`` (e.g. ``campaign:run-1``) makes the
process sleep for ever at that point (a hung run)."""


def hang_point(stage: str, point: str) -> None:
    """Sleep for ever if ``CAPTUREKIT_HANG_AT`` names ``stage:point`` (tests only)."""
    if os.environ.get(HANG_ENV) == f"{stage}:{point}":
        log.warning("%s:%s: hanging (%s)", stage, point, HANG_ENV)
        while True:
            time.sleep(1.0)


def commit_points(names: Sequence[str]) -> list[str]:
    """The points of a commit of ``names`` where ``fault_point`` can kill, in order."""
    return ["staged", "journal", *(f"rename:{n}" for n in names), "manifest"]


def die_with_parent() -> None:
    """Have the kernel SIGKILL this (child) process when its parent dies (Linux only)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: children outlive a killed parent
        pass


def ensure_run_folder(run_dir: Path) -> Path:
    """Create ``run_dir`` if needed, prove it writable and recover what a killed stage
    left there (``recover_run_folder``); one clear error otherwise."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / f".write-probe-{uuid.uuid4().hex}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise RunFolderError(
            f"{run_dir}: run folder is not writable ({exc.strerror or exc})"
        ) from None
    for path in recover_run_folder(run_dir):
        log.warning("%s: recovered, left by an interrupted stage", path)
    return run_dir


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def atomic_path(final: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``final`` (file or folder); on success it replaces
    ``final`` in one rename, on failure it is removed and ``final`` is left as it was."""
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp = final.with_name(f".{final.name}.tmp-{tag}")
    try:
        yield tmp
    except BaseException:
        _remove(tmp)
        raise
    if tmp.is_dir():
        # A folder cannot replace a folder in one rename: move the old one aside first,
        # so that at every instant one complete version exists.
        old = final.with_name(f".{final.name}.old-{tag}")
        if final.exists():
            os.replace(final, old)
        os.replace(tmp, final)
        _remove(old)
    else:
        os.replace(tmp, final)


class Staging:
    """A stage's staging folder in the run folder: outputs are written under ``path(name)``
    and appear in the run folder only with ``commit``."""

    def __init__(self, run_dir: Path, stage: str) -> None:
        self.run_dir = run_dir
        self.stage = stage
        self.dir = run_dir / f".staging-{stage}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        (self.dir / _OUT).mkdir(parents=True)

    def path(self, name: str) -> Path:
        """Where to write the output ``name`` (relative to the run folder)."""
        p = self.dir / _OUT / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    @property
    def out(self) -> Path:
        """The folder that mirrors the run folder for the staged outputs."""
        return self.dir / _OUT

    def commit(self, names: Sequence[str], manifest_path: Path, manifest_bytes: bytes) -> None:
        """Rename the staged ``names`` into the run folder and replace the manifest, as one
        step that ``recover_run_folder`` finishes if the process dies part-way."""
        missing = [n for n in names if not (self.dir / _OUT / n).exists()]
        if missing:
            raise RunFolderError(f"{self.dir}: staged output {missing[0]} was not written")
        fault_point(self.stage, "staged")
        journal = {
            "stage": self.stage,
            "names": list(names),
            "manifest": manifest_path.name,
            "manifest_text": manifest_bytes.decode("utf-8"),
        }
        _write_synced_atomic(self.dir / _JOURNAL, json.dumps(journal).encode())
        _fsync_dir(self.dir)
        fault_point(self.stage, "journal")
        _roll_forward(self.run_dir, self.dir, journal)

    def discard(self) -> None:
        """Remove the staging folder (the stage failed: the run folder is unchanged)."""
        _remove(self.dir)


@contextlib.contextmanager
def staging(run_dir: Path, stage: str) -> Iterator[Staging]:
    """A ``Staging`` for one stage's outputs, removed if the stage fails before commit."""
    st = Staging(run_dir, stage)
    try:
        yield st
    finally:
        st.discard()


def _roll_forward(run_dir: Path, staging_dir: Path, journal: dict[str, Any]) -> None:
    """Finish a journaled commit; idempotent, so recovery can run it again after a kill."""
    stage = str(journal["stage"])
    for name in journal["names"]:
        src, dst = staging_dir / _OUT / name, run_dir / name
        if not src.exists() and not src.is_symlink():
            continue  # renamed in before the kill
        dst.parent.mkdir(parents=True, exist_ok=True)
        if dst.exists():
            trash = staging_dir / _TRASH / name
            trash.parent.mkdir(parents=True, exist_ok=True)
            _remove(trash)
            os.replace(dst, trash)
        os.replace(src, dst)
        fault_point(stage, f"rename:{name}")
    manifest = run_dir / str(journal["manifest"])
    _write_synced_atomic(manifest, str(journal["manifest_text"]).encode("utf-8"))
    fault_point(stage, "manifest")
    _remove(staging_dir)


def recover_run_folder(folder: Path) -> list[Path]:
    """Finish or roll back what killed writers left at the top of ``folder``: a staging
    folder with a journal is committed, one without is removed; a temporary
    ``.NAME.tmp-*`` is removed and a ``.NAME.old-*`` folder put back if ``NAME`` is
    missing. Entries of a writer still alive are left alone. Returns the paths handled."""
    handled: list[Path] = []
    if not folder.is_dir():
        return handled
    for path in sorted(folder.iterdir()):
        m = _STAGING.match(path.name)
        if m is not None:
            if _alive(int(m["pid"])):
                continue
            journal = _read_journal(path / _JOURNAL)
            if journal is not None:
                _roll_forward(folder, path, journal)
            else:
                _remove(path)
            handled.append(path)
            continue
        t = _TEMP.match(path.name)
        if t is not None and not (t["pid"] and _alive(int(t["pid"]))):
            _undo_temporary(path, t)
            handled.append(path)
    return handled


def _read_journal(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None  # no journal, or one not completely written: the commit never began
    ok = isinstance(data, dict) and isinstance(data.get("names"), list)
    return data if ok else None


def _undo_temporary(path: Path, m: re.Match[str]) -> None:
    final = path.with_name(m["name"])
    if m["kind"] == "old" and not final.exists():
        os.replace(path, final)
    else:
        _remove(path)


def recover_interrupted(folder: Path) -> list[Path]:
    """``recover_run_folder``, and the temporaries of killed writers in subfolders."""
    handled = recover_run_folder(folder)
    if not folder.is_dir():
        return handled
    for root, dirs, files in os.walk(folder):
        if Path(root) == folder:
            dirs[:] = [d for d in dirs if _TEMP.match(d) is None and _STAGING.match(d) is None]
            continue
        for name in [*dirs, *files]:
            m = _TEMP.match(name)
            if m is None or (m["pid"] and _alive(int(m["pid"]))):
                continue
            path = Path(root) / name
            _undo_temporary(path, m)
            handled.append(path)
        dirs[:] = [d for d in dirs if _TEMP.match(d) is None]
    return handled


def atomic_write_bytes(final: Path, data: bytes) -> None:
    """Write ``data`` to ``final`` atomically (fsynced before the rename)."""
    _write_synced_atomic(final, data)


def _write_synced_atomic(final: Path, data: bytes) -> None:
    with atomic_path(final) as tmp:
        _write_synced(tmp, data)


def _write_synced(path: Path, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
