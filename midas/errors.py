"""The one exception type for user mistakes: the CLI prints its message as one sentence, without a traceback."""


class MidasError(Exception):
    """A bad input from the user (a task name, a file, a shape); the message names the input and what was expected."""


def reason(error: BaseException, limit: int = 200) -> str:
    """What a library's exception says, fit for the parentheses of a one-line MidasError: whitespace runs (newlines
    too) become one space, other control characters are shown escaped, and it is cut at ``limit`` characters."""
    text = " ".join(str(error).split()) or type(error).__name__
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return text if len(text) <= limit else text[:limit - 1] + "…"
