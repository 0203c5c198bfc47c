"""The subcommands of ``espace-live``, one module each, each with ``main(args) -> int``."""
