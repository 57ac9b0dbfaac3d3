"""Closed-loop subcommands (``study run``), registered by :mod:`study.cli`."""

from __future__ import annotations

import argparse


def add_run_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register the closed-loop subcommands (added with the closed loop)."""
    return None
