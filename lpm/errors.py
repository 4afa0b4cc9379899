"""Errors raised for bad input, reported by the command line as one line."""

from __future__ import annotations

from pathlib import Path


class LpmInputError(ValueError):
    """Malformed or unusable input, with the file it concerns.

    Parameters
    ----------
    source : str or Path
        The file or folder the problem was found in.
    problem : str
        What is wrong, in a few words.
    """

    def __init__(self, source: str | Path, problem: str) -> None:
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")


# Exit statuses of the command line, as the shell reports commands stopped by a signal.
INTERRUPTED = 130  # SIGINT (Ctrl-C)
BROKEN_PIPE = 141  # SIGPIPE: the output pipe was closed
