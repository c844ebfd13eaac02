"""Errors every part may raise to the command line (a leaf module: imports nothing of ours)."""

__all__ = ["UsageError"]


class UsageError(Exception):
    """Bad command-line input found after parsing: one line on stderr, exit status 2."""
