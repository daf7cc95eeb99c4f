"""Errors for motion files: always name the file, the field and what was expected."""

from __future__ import annotations


class MotionFormatError(ValueError):
    def __init__(self, path, field: str | None, problem: str):
        self.path = str(path)
        self.field = field
        self.problem = problem
        where = f"{self.path}: field '{field}'" if field else self.path
        super().__init__(f"{where}: {problem}")
