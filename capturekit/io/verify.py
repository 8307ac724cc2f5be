"""Inputs checked before a stage uses them: each artifact against the SHA-256 the manifest
recorded for it, so that a file changed or damaged since its stage wrote it is one clear
error naming the file and that stage (``--no-verify``, or ``CAPTUREKIT_NO_VERIFY=1``,
skips the check). Decoding errors of readers that are not capturekit's are mapped to
``ArtifactError`` by ``guarded``."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TypeVar

from capturekit.errors import ArtifactError, CaptureKitError
from capturekit.io import catalog
from capturekit.io.manifest import MANIFEST, read_manifest, sha256_file

NO_VERIFY_ENV = "CAPTUREKIT_NO_VERIFY"
T = TypeVar("T")


def verification_enabled() -> bool:
    """False when ``--no-verify`` (``CAPTUREKIT_NO_VERIFY=1``) was given."""
    return os.environ.get(NO_VERIFY_ENV, "") in ("", "0")


def _writer(relative: str) -> str:
    for a in catalog.CATALOG:
        if a.root is catalog.Root.RUN and a.covers(relative):
            return a.stage
    raise ArtifactError(f"{relative}: not an artifact of a run folder (io.catalog)")


def verify_inputs(run_dir: Path, inputs: Iterable[str], stage: str) -> None:
    """Check that each input exists and, unless verification is off, that its files have
    the SHA-256 the manifest records for the stage that wrote it. An input whose stage
    has no entry in the manifest (written by hand) is only checked for existence."""
    manifest = read_manifest(run_dir)  # a malformed manifest fails here, before any work
    for relative in inputs:
        path = run_dir / relative
        writer = _writer(relative)
        if not path.exists():
            raise ArtifactError(f"{path}: not found (written by `capturekit {writer}`)")
        entry = manifest["stages"].get(writer)
        if not verification_enabled() or not isinstance(entry, dict):
            continue
        recorded = {
            name: value
            for name, value in entry.get("artifacts", {}).items()
            if name == relative or name.startswith(f"{relative}/")
        }
        if not recorded:
            continue
        on_disk = (
            {p.relative_to(run_dir).as_posix() for p in path.rglob("*") if p.is_file()}
            if path.is_dir()
            else {relative}
        )
        extra = sorted(on_disk - recorded.keys())
        if extra:
            raise ArtifactError(
                f"{run_dir / extra[0]}: not recorded in {MANIFEST} for stage {writer} "
                f"(rerun `capturekit {writer}`, or --no-verify)"
            )
        for name, value in sorted(recorded.items()):
            file = run_dir / name
            if not file.is_file():
                raise ArtifactError(
                    f"{file}: missing, recorded in {MANIFEST} by stage {writer} "
                    f"(rerun `capturekit {writer}`)"
                )
            try:
                digest = sha256_file(file)
            except OSError as exc:
                raise ArtifactError(f"{file}: unreadable ({exc.strerror or exc})") from None
            if digest != value["sha256"]:
                raise ArtifactError(
                    f"{file}: SHA-256 differs from {MANIFEST} (written by stage {writer}); "
                    f"rerun `capturekit {writer}`, or --no-verify to use it as it is"
                )


def guarded(items: Iterable[T], path: Path, what: str) -> Iterator[T]:
    """``items`` (a reader's iterator), with any decoding error of a third-party reader
    (MCAP, CDR, Arrow) turned into one ``ArtifactError`` naming ``path``."""
    it = iter(items)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except CaptureKitError:
            raise
        except Exception as exc:
            raise ArtifactError(
                f"{path}: damaged {what} ({type(exc).__name__}: {str(exc)[:120]})".replace(
                    "\n", " "
                )
            ) from None
        yield item
