"""Deterministic stop points for the fault suite: ``DEEPLO_STOP_AFTER=<unit>:<N>[:<signal>]`` sends the process a
signal (INT, as Ctrl-C, by default; TERM; KILL) once a stage has finished its N-th unit (``blocks``, ``steps``).

A process that leads its own process group (a test starts it so) signals the whole group, as a terminal's Ctrl-C
reaches a command and the workers it started. Without the variable `stop_point` does nothing.
"""

from __future__ import annotations

import os
import signal
from collections import Counter

STOP_ENV = "DEEPLO_STOP_AFTER"
_done: Counter = Counter()


def stop_point(unit: str) -> None:
    """Count one finished ``unit``; signal when ``$DEEPLO_STOP_AFTER`` asks for it at this count."""
    spec = os.environ.get(STOP_ENV)
    if not spec:
        return
    parts = spec.split(":")
    name = parts[2] if len(parts) == 3 else "INT"
    if len(parts) not in (2, 3) or not parts[1].isdigit() or not hasattr(signal, f"SIG{name}"):
        raise ValueError(f"${STOP_ENV}={spec!r}: expected <unit>:<N>[:<signal>], e.g. blocks:2:TERM")
    if parts[0] != unit:
        return
    _done[unit] += 1
    if _done[unit] == int(parts[1]):
        number = getattr(signal, f"SIG{name}")
        if os.getpgrp() == os.getpid():
            os.killpg(os.getpid(), number)
        else:
            os.kill(os.getpid(), number)
