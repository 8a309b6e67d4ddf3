"""The one exception type for user mistakes: the CLI prints its message as one sentence, without a traceback."""


class MidasError(Exception):
    """A bad input from the user (a task name, a file, a shape); the message names the input and what was expected."""
