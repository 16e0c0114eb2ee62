"""The one exception root of Flywheel; the CLI maps each subclass to an exit code in one place."""

from __future__ import annotations


class FlywheelError(Exception):
    """Root of every error Flywheel reports to a user: the message is one actionable line."""


class UsageError(FlywheelError):
    """A command line, name or reference that is malformed."""


class WorkspaceError(FlywheelError):
    """No workspace found, or its configuration is invalid."""


class NotFoundError(FlywheelError):
    """A dataset, version or tag that does not exist."""


class InvalidDatasetError(FlywheelError):
    """A dataset folder that is not a complete, readable LeRobot v3.0 dataset."""


class ConflictError(FlywheelError):
    """An operation refused because it would break the store's guarantees (e.g. removing a parent)."""


class IntegrityError(FlywheelError):
    """Stored bytes that no longer match the catalog."""


class DiskFullError(FlywheelError):
    """A write that found its disk full (or over quota); what was being written is discarded."""


class GateFailed(FlywheelError):
    """A CI gate of `flywheel report` (--fail-below, --fail-on-regression) that the newest iteration does not pass."""
