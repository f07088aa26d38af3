"""What the runtime-assurance loops keep of their past (plans, certificates, log entries): all of
it by default (the studies' figures and checks read it), the newest ``keep`` in a long-running
control loop, whose memory (and the garbage collector's pauses over it) would otherwise grow with
every step."""

from __future__ import annotations

from typing import Any

import numpy as np


def checked_keep(keep: Any, least: int = 1) -> int | None:
    """``keep`` validated: None (keep everything) or an integer >= ``least``."""
    if keep is None:
        return None
    if isinstance(keep, bool) or not isinstance(keep, (int, np.integer)) or keep < least:
        raise ValueError(f"keep must be None (everything) or an integer >= {least}, got {keep!r}")
    return int(keep)


def append_bounded(items: list, item: Any, keep: int | None) -> None:
    """Append ``item``, then drop the oldest beyond the newest ``keep`` (None: none dropped)."""
    items.append(item)
    if keep is not None and len(items) > keep:
        del items[: len(items) - keep]
