"""``espace-live landmarks``: not in this build yet (its issue is open; see README, Status)."""

from __future__ import annotations

import argparse

from espace_live.errors import EspaceError


def main(args: argparse.Namespace) -> int:
    raise EspaceError("'espace-live landmarks' is not in this build yet (see README, Status)")
