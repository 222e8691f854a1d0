"""`sieve report` (not built yet: the owner of this subcommand replaces this module)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    sub.add_parser("report", help="(not built yet)")
