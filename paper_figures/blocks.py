"""Generated blocks of the documentation pages: the part of a page between two marker lines is
rewritten from results by a script (``make figures``, ``make benchmark``), so that no number in it is
typed by hand; a test checks that the committed block is what the results give."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from paper_figures.paths import ROOT
from study.common.atomic import write_text
from study.common.errors import InputError


@dataclass(frozen=True)
class Block:
    """The block named ``name`` of ``page``, written by ``writer`` (a make target and a script)."""

    page: Path
    name: str
    writer: str

    @property
    def begin(self) -> str:
        """The opening marker line."""
        return f"<!-- generated: {self.name}, by {self.writer} -->"

    @property
    def end(self) -> str:
        """The closing marker line."""
        return f"<!-- /generated: {self.name} -->"

    def _pattern(self) -> re.Pattern[str]:
        return re.compile(re.escape(self.begin) + r"\n(.*?)" + re.escape(self.end), re.S)

    def current(self) -> str:
        """The block's text as the page has it; :class:`InputError` if the markers are missing."""
        m = self._pattern().search(self.page.read_text())
        if not m:
            where = str(self.page.relative_to(ROOT))
            raise InputError(where, f"the markers {self.begin} ... {self.end} are missing")
        return m.group(1)

    def write(self, text: str) -> None:
        """Replace the block's text by ``text`` (the markers must be there)."""
        self.current()
        page = self.page.read_text()
        write_text(self._pattern().sub(lambda _: f"{self.begin}\n{text}{self.end}", page), self.page)
