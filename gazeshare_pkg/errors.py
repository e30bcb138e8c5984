"""The one exception for bad user input (files, tables, cue logs, flags)."""

MAX_MESSAGE_CHARS = 600
"""The longest message an :class:`InputError` carries (readers quote at most 80 characters
of the input; this bounds what a library's own text adds)."""


class InputError(ValueError):
    """Bad input, with a one-line message naming the file, line/field and what is wrong.

    The CLI prints the message and exits 1; no traceback. Core code raises it (or a
    plain ``ValueError`` for programming errors); only the shell catches it. A message
    longer than :data:`MAX_MESSAGE_CHARS` is cut in the middle (its start names the file,
    its end says what is wrong), and characters that cannot be printed are escaped.
    """

    def __init__(self, message="", *rest):
        text = str(message)
        if len(text) > MAX_MESSAGE_CHARS:
            half = MAX_MESSAGE_CHARS // 2 - 3
            text = f"{text[:half]} ... {text[-half:]}"
        text = text.encode("utf-8", "backslashreplace").decode("utf-8")
        super().__init__(text, *rest)
