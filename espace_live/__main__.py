"""``python -m espace_live`` is the ``espace-live`` command."""

from espace_live.cli import main

raise SystemExit(main())
