"""Errors as one line, for messages that name their cause without a traceback."""

from __future__ import annotations


def one_line(error: BaseException) -> str:
    """An error's message as one line: an OS error as ``file: reason``; for an error re-raised from a DataLoader
    worker (torch puts the worker's traceback in the message), the original's last line without its type."""
    if isinstance(error, OSError) and error.filename is not None and error.strerror:
        kind = (
            " (a file is in the way of the folder)" if isinstance(error, (FileExistsError, NotADirectoryError)) else ""
        )
        return f"{error.filename}: {error.strerror}{kind}"
    text = str(error.args[0]) if isinstance(error, KeyError) and error.args else str(error)
    lines = [line for line in text.strip().splitlines() if line.strip()]
    if "Original Traceback" in text and lines:
        return lines[-1].split(": ", 1)[-1]
    return lines[0] if lines else type(error).__name__
