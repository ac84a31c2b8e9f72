"""Errors that reach the user as one readable line (exit status 2)."""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input: a scenario file, a command-line value.

    Parameters
    ----------
    message : str
        What is wrong and, where it helps, what to do.
    file : str, optional
        The file that holds the bad value.
    key : str, optional
        Dotted key path inside the file, e.g. ``axes.paper.dmax``.
    """

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None):
        self.message = message
        self.file = file
        self.key = key
        super().__init__(str(self))

    def __str__(self) -> str:
        where = ": ".join(p for p in (self.file, self.key) if p)
        return f"{where}: {self.message}" if where else self.message

    def at(self, *, file: str | None = None, key: str | None = None) -> "InputError":
        """Return a copy located at ``file`` and ``key`` (prefixing the key path)."""
        if key and self.key:
            key = f"{key}.{self.key}"
        return InputError(self.message, file=file or self.file, key=key or self.key)
