"""Live control of a running restyle (DESIGN §3.7): settings that blend in between frames, a
small HTTP server with a page and a JSON API, and terminal keys."""

from espace_live.control.state import BLEND_FRAMES, Control, Settings

__all__ = ["BLEND_FRAMES", "Control", "Settings"]
