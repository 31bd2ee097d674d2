"""Names as file-name parts."""

from __future__ import annotations

import re


def slug(name: str) -> str:
    """A method or group name as a file-name part."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "method"
