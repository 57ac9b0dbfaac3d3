"""The command line of every paper_figures script: ``--help`` describes the script (its module
docstring), each option with its default, and the files it reads and writes, and exits without
running anything."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

from paper_figures.paths import ROOT
from study.common.errors import InputError


class _Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keep the docstring's line breaks and show every option's default (an option whose default
    is None says in its help what it means)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None:
            return action.help
        return super()._get_help_string(action)


def _show(paths: Iterable[Path]) -> str:
    out = []
    for p in paths:
        try:
            out.append(str(Path(p).resolve().relative_to(ROOT)))
        except ValueError:
            out.append(str(p))
    return ", ".join(out) or "nothing"


def parser(
    doc: str | None, script: str, inputs: Iterable[Path] = (), outputs: Iterable[Path] = ()
) -> argparse.ArgumentParser:
    """An argument parser for the module file ``script`` whose help is ``doc`` plus a "reads /
    writes" epilog."""
    ins, outs = list(inputs), list(outputs)
    epilog = "\n".join(
        ([f"reads: {_show(ins)}"] if ins else []) + ([f"writes: {_show(outs)}"] if outs else [])
    )
    prog = f"python -m {Path(script).parent.name}.{Path(script).stem}"
    return argparse.ArgumentParser(
        prog=prog, description=doc, epilog=epilog or None, formatter_class=_Formatter
    )


def parse_args(
    doc: str | None,
    script: str,
    argv: list[str] | None,
    inputs: Iterable[Path] = (),
    *,
    outputs: Iterable[Path] = (),
    add: Callable[[argparse.ArgumentParser], None] | None = None,
) -> argparse.Namespace:
    """Parse ``argv`` for the script ``script`` (its ``__file__``) documented by ``doc``; ``add`` adds
    the script's own options. ``--help`` prints and exits (status 0) before the script does any
    work."""
    ap = parser(doc, script, inputs, outputs)
    if add is not None:
        add(ap)
    return ap.parse_args(argv)


def run_main(main: Callable[[], object]) -> int:
    """Run a script's ``main``; bad input (:class:`InputError`, e.g. a missing or malformed result
    file) becomes one line on stderr and exit status 2, as in the ``study`` command."""
    try:
        code = main()
    except InputError as exc:
        sys.stderr.write(f"{Path(sys.argv[0]).stem}: error: {exc}\n")
        return 2
    return code if isinstance(code, int) else 0
