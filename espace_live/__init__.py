"""espace-live: change the apparent facial expression of a speaker, live, on a CPU."""

from espace_live.errors import EspaceError
from espace_live.media.frames import Frame

__all__ = ["EspaceError", "Frame"]
__version__ = "0.1.0"
