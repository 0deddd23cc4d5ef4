"""Shared behaviour of the console scripts: one-line errors instead of tracebacks."""

from __future__ import annotations

import sys
from typing import Callable


def run_cli(prog: str, main: Callable[[], None]) -> None:
    """Run `main`; a ValueError or OSError (bad input) ends the program with `prog: error: ...`."""
    try:
        main()
    except (ValueError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
