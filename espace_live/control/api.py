"""The control API's words (DESIGN §3.7), apart from any HTTP library: the ``--control`` address,
the ``POST /state`` body, and the ``GET /state`` document.

Everything that reads a request either returns a value or raises :class:`ApiError` with an HTTP
status and a one-line reason; nothing is changed until the whole request has been read.
"""

from __future__ import annotations

import ipaddress
import json
import math
from typing import Any

from espace_live.control.state import Control, check_strength, mix_text
from espace_live.errors import EspaceError, UsageError

#: Largest request body accepted, in bytes.
MAX_BODY = 4096
#: The keys ``POST /state`` takes.
KEYS = ("style", "from", "strength", "bypass")
DEFAULT_HOST = "127.0.0.1"


class ApiError(EspaceError, ValueError):
    """A request that is refused: ``status`` (4xx) and a one-line reason."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(reason)
        self.status = status


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` (``8080``, ``0.0.0.0:8080``, ``[::1]:8080``) → (host, port).

    Raises
    ------
    UsageError
        Not of that form, or a port outside 0..65535 (0: any free port).
    """
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not host or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise UsageError(f"--control takes [HOST:]PORT (e.g. 8080 or 0.0.0.0:8080), got {text!r}")
    return host, int(port_text)


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (``localhost``, 127.0.0.0/8, ``::1``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _no_constants(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def parse_changes(body: bytes) -> dict[str, Any]:
    """The body of ``POST /state`` → keyword arguments for :meth:`Control.update`.

    Raises
    ------
    ApiError
        413 for a body over :data:`MAX_BODY`; 400 for bad UTF-8 or JSON, anything but an
        object, an unknown key, or a value of the wrong type.
    """
    if len(body) > MAX_BODY:
        raise ApiError(413, f"request body over {MAX_BODY} bytes")
    try:
        doc = json.loads(body.decode("utf-8"), parse_constant=_no_constants)
    except UnicodeDecodeError:
        raise ApiError(400, "request body is not UTF-8") from None
    except RecursionError:
        raise ApiError(400, "bad JSON: nested too deeply") from None
    except ValueError as exc:
        raise ApiError(400, f"bad JSON: {str(exc).splitlines()[0]}") from None
    if not isinstance(doc, dict):
        raise ApiError(400, "POST /state takes a JSON object, e.g. {\"style\": \"angry\"}")
    unknown = [k for k in doc if k not in KEYS]
    if unknown:
        raise ApiError(400, f"unknown key {unknown[0][:40]!r}: POST /state takes "
                       f"{', '.join(KEYS)}")
    changes: dict[str, Any] = {}
    for key in ("style", "from"):
        if key in doc:
            v = doc[key]
            if not isinstance(v, str | dict):
                raise ApiError(400, f"{key} must be a style name, a mix string or an object "
                               "of weights")
            changes["style" if key == "style" else "source"] = v
    if "strength" in doc:
        try:
            changes["strength"] = check_strength(doc["strength"])
        except UsageError as exc:
            raise ApiError(400, str(exc)) from None
    if "bypass" in doc:
        if not isinstance(doc["bypass"], bool):
            raise ApiError(400, f"bypass must be true or false, got {doc['bypass']!r:.40}")
        changes["bypass"] = doc["bypass"]
    return changes


def apply_changes(control: Control, changes: dict[str, Any]) -> None:
    """Request ``changes`` all at once, or none of them (400 with the reason)."""
    try:
        control.update(**changes)
    except UsageError as exc:
        raise ApiError(400, str(exc).splitlines()[0]) from None


def state_document(control: Control, *, source_style: str | None,
                   figures: dict[str, float]) -> dict[str, Any]:
    """What ``GET /state`` returns (DESIGN §3.7).

    Parameters
    ----------
    source_style : str or None
        What ``auto`` decided last (None: not yet, or a given source).
    figures : dict
        Live figures (fps, latency, drops, restarts, frames).
    """
    r = control.requested()
    styles = control.styles
    return {
        "style": mix_text(r.target, styles),
        "from": mix_text(r.source, styles),
        "strength": r.strength,
        "bypass": r.bypass,
        "styles": list(styles),
        "source_style": source_style if r.source is None else mix_text(r.source, styles),
        "stats": {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                  for k, v in figures.items()},
    }
