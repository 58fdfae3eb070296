"""User-facing input errors.

Every problem with user input (a config key, a mesh file, a data file, an EXR)
raises :class:`InputError` with a one-line message that names the file and the
field or defect. The CLI turns it into that line on stderr and exit code 2.
"""


class InputError(ValueError):
    """Bad user input: the message is one line naming the file and the problem."""

    def __init__(self, message: str, *, path=None, key: str | None = None):
        parts = []
        if path is not None:
            parts.append(str(path))
        if key:
            parts.append(key)
        parts.append(message)
        super().__init__(": ".join(parts))
        self.path = path
        self.key = key


class ConfigError(InputError):
    """A config file (or a ``--set`` override) is malformed or out of range."""


class RunFailed(RuntimeError):
    """A part of a run (a section of an experiment) failed on valid input: the
    CLI prints this one line and exits 1, and no run folder is kept."""
