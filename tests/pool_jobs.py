"""Module-level jobs for the worker-pool tests (a spawned worker imports them by name)."""

from __future__ import annotations

import time
from pathlib import Path


def mark(folder: str, i: int, seconds: float = 0.0) -> int:
    """Write ``folder/i`` after ``seconds``; return ``i``."""
    time.sleep(seconds)
    Path(folder, str(i)).write_text("ran")
    return i


def fail(seconds: float = 0.0) -> None:
    time.sleep(seconds)
    raise RuntimeError("job failed")
