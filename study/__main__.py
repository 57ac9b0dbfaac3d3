"""Entry point for ``python -m study``."""

from study.cli.main import main

raise SystemExit(main())
