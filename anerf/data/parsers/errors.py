"""The one exception the dataset parsers raise for bad input files."""

from __future__ import annotations

from pathlib import Path

__all__ = ["DatasetError", "DatasetWarning"]


class DatasetError(ValueError):
    """A dataset file is missing, malformed or inconsistent.

    The message always starts with the offending file, then the field when one applies::

        transforms_train.json: field 'frames[3].transform_matrix': expected a 4x4 matrix, got shape (3, 4)

    Attributes:
        path: the file (or folder) at fault, or ``None``.
        field: dotted / indexed name of the field at fault (``"frames[3].transform_matrix"``), or ``None``.
        reason: the bare explanation, without file and field.
    """

    def __init__(self, path: str | Path | None, reason: str, field: str | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self.field = field
        self.reason = reason
        super().__init__(self._format())

    def _format(self) -> str:
        parts = []
        if self.path is not None:
            parts.append(str(self.path))
        if self.field is not None:
            parts.append(f"field {self.field!r}")
        parts.append(self.reason)
        return ": ".join(parts)

    def __reduce__(self):  # keep the exception picklable (DataLoader workers re-raise it)
        return (type(self), (self.path, self.reason, self.field))


class DatasetWarning(UserWarning):
    """Recoverable dataset problems (missing images, skipped files, ignored distortion)."""
