"""One error type for bad input, so every layer can say *which file* and *what is wrong*."""
from __future__ import annotations

import os


class InputError(ValueError):
    """Bad user input: an unreadable, truncated, empty or inconsistent file.

    The message always starts with the file, so a user sees at once what to fix:
    ``InputError("clip.bvh", "line 12: expected 6 channels, found 3")``
    -> ``clip.bvh: line 12: expected 6 channels, found 3``.
    """

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(problem if self.path is None else f"{self.path}: {problem}")
