"""Input errors: one exception type for everything a user can get wrong.

Every error raised for bad input (scenario, terrain map, rover model, CLI
arguments) is an :class:`InputError` that names the file, the key (a dotted
path into the file, e.g. ``zones[2].mu``) and what is wrong. The CLI prints it
as one line and exits with status 2, before anything is simulated.
"""

from __future__ import annotations

import os


def printable(text: str) -> str:
    """``text`` with each character that is not printable written as its escape (``\n``,
    ``\x00``): a file name or key quoted in an error stays on one line."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def one_line(message: str) -> str:
    """``message`` on one line: its non-blank lines joined by "; " (MuJoCo's XML parser
    writes several)."""
    return "; ".join(line.strip() for line in str(message).splitlines() if line.strip())


class InputError(ValueError):
    """Bad user input: ``file: key: message``.

    Args:
        file: the file the bad value came from (``"<cli>"`` or ``"<dict>"``
            when there is no file).
        key: dotted path of the offending entry (``"zones[1].vertices_m"``).
        message: what is wrong, in words a user can act on.
    """

    def __init__(self, file: str, key: str, message: str) -> None:
        self.file = printable(str(file))
        self.key = key = printable(key)  # (a key may hold any character: "a\nb" = 1)
        self.message = message = one_line(message)
        where = f"{self.file}: {key}" if key else self.file
        super().__init__(f"{where}: {message}")


class InputWarning(UserWarning):
    """An input that runs but may not do what was meant (the CLI prints it in one line)."""


class OutputError(OSError):
    """An output could not be written: ``path: message`` in one line (the CLI exits 1).

    The run stops at a block boundary and every file it has open is closed, so what was
    written up to there stays readable (docs/mission-loop.md, "A full disk")."""

    def __init__(self, path: str | os.PathLike, message: str) -> None:
        self.path = printable(str(path))
        self.message = one_line(message)
        super().__init__(f"{self.path}: {self.message}")
