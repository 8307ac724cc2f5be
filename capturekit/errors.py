"""The capturekit error hierarchy.

Every error a user can cause (a bad file, a bad key, an unwritable folder) is a
``CaptureKitError``; the CLI turns it into one line on stderr and exit code 2.
"""

from __future__ import annotations


class CaptureKitError(Exception):
    """Base of all errors capturekit raises on purpose."""


class ScenarioError(CaptureKitError):
    """A scenario file or override is malformed or holds a bad value."""


class ArtifactError(CaptureKitError):
    """An input artifact is missing, unreadable or inconsistent."""


class EventsError(ArtifactError):
    """events.json (or a mission-events record) is missing a key or holds a bad value."""


class RunFolderError(CaptureKitError):
    """The run folder cannot be created or written."""


class DegenerateGeometryError(CaptureKitError):
    """Points that should span a frame do not (coincident or collinear)."""
