"""The error types the CLI turns into one line (docs/file-formats.md, errors).

:class:`InputError` is bad user input: exit 2, naming the file and the key.
:class:`OutputError` is an output the toolkit refuses to write (a NaN or infinity in a
JSON document, usually the trace of a numerical failure): exit 1, naming the output file
and the key of the bad value. Both print as one line, never a traceback.
"""


class _LocatedError(Exception):
    """An error that prints as ``FILE: KEY: message``, one line."""

    def __init__(self, file, key, message):
        self.file = str(file)
        self.key = str(key) if key is not None else ""
        self.message = message
        where = f"{self.file}: {self.key}" if self.key else self.file
        super().__init__(f"{where}: {message}")


class InputError(_LocatedError):
    """Bad input: names the file and the offending key (or line/column).

    ``str(err)`` is the single line the CLI prints, e.g.
    ``problems/bile_duct.toml: robot.n_links: must be an integer >= 1, got 0``.
    """


class OutputError(_LocatedError):
    """An output that must not be written (nothing is left on disk when it is raised).

    Same one-line form as :class:`InputError`: ``out/solution.json: steps[2].field_T[0]:
    is NaN; JSON outputs hold finite numbers only``.
    """
