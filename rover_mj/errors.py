"""Input errors: one exception type for everything a user can get wrong.

Every error raised for bad input (scenario, terrain map, rover model, CLI
arguments) is an :class:`InputError` that names the file, the key (a dotted
path into the file, e.g. ``zones[2].mu``) and what is wrong. The CLI prints it
as one line and exits with status 2, before anything is simulated.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input: ``file: key: message``.

    Args:
        file: the file the bad value came from (``"<cli>"`` or ``"<dict>"``
            when there is no file).
        key: dotted path of the offending entry (``"zones[1].vertices_m"``).
        message: what is wrong, in words a user can act on.
    """

    def __init__(self, file: str, key: str, message: str) -> None:
        self.file = str(file)
        self.key = key
        # one line, always: a multi-line message (MuJoCo's XML parser, for one) is joined
        message = "; ".join(line.strip() for line in str(message).splitlines() if line.strip())
        self.message = message
        where = f"{self.file}: {key}" if key else self.file
        super().__init__(f"{where}: {message}")


class InputWarning(UserWarning):
    """An input that runs but may not do what was meant (the CLI prints it in one line)."""
