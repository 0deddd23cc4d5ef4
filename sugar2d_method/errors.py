"""Errors that end a command with a one-line message instead of a traceback."""

from __future__ import annotations


class NotImplementedYet(SystemExit):
    """A component of the method that this version does not provide yet."""

    def __init__(self, component: str) -> None:
        super().__init__(f"not implemented yet: {component}")
