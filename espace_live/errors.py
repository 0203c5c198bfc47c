"""The one exception family of espace-live.

Every error the package raises on purpose is an :class:`EspaceError` and also the builtin that
fits it, so callers can catch either. ``exit_code`` is what the command line exits with.
"""

from __future__ import annotations


class EspaceError(Exception):
    """Base of every deliberate espace-live error; its message is one line for the user."""

    exit_code: int = 1


class UsageError(EspaceError, ValueError):
    """A bad command-line value or option combination (exit status 2)."""

    exit_code = 2


class InputError(EspaceError, OSError):
    """An input that is missing, unreadable, or holds no video stream."""


class OutputError(EspaceError, OSError):
    """An output that cannot be opened or written (full disk, closed pipe, bad URL)."""


class DeviceError(EspaceError, OSError):
    """A camera, microphone or virtual camera that is missing or stopped delivering."""


class MissingDependencyError(EspaceError, ImportError):
    """An optional dependency (extra) or system library that is not installed."""


class ModelError(EspaceError, ValueError):
    """A model folder that is missing, corrupt, tampered with, or of another schema."""


class NoFaceError(EspaceError, LookupError):
    """No face was found where one was required."""
