"""``python -m legibml``: the command line."""

from legibml.cli import main

raise SystemExit(main())
