"""Entry point for ``python -m study``."""

from study.cli import main

raise SystemExit(main())
