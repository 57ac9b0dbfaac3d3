"""Entry point for ``python -m study``."""

from study.cli.main import main

# guarded, so that importing the module (a documentation build listing every module) runs nothing
if __name__ == "__main__":
    raise SystemExit(main())
