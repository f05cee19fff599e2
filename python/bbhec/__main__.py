"""``python -m bbhec``: the command-line interface (same as the ``bbhec`` command)."""
from .cli import main

if __name__ == "__main__":
    raise SystemExit(main())
