"""Subcommands of the ``bbhec`` CLI: each module has ``add_parser(subparsers)`` and
``run(args) -> int`` (see docs/CONTRACTS.md)."""
