"""The one exception for bad user input (files, tables, cue logs, flags)."""


class InputError(ValueError):
    """Bad input, with a one-line message naming the file, line/field and what is wrong.

    The CLI prints the message and exits 1; no traceback. Core code raises it (or a
    plain ``ValueError`` for programming errors); only the shell catches it.
    """
