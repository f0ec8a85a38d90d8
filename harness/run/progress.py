"""Progress of simulated time on the terminal (tqdm), for one run or several at once."""

from __future__ import annotations

import sys
import threading
from collections.abc import Sequence
from typing import Any

from tqdm import tqdm


class SimTimeBar:
    """One bar over the simulated time of one or more runs, s.

    Parameters
    ----------
    names : sequence of str
        The runs (their simulated times add up to the bar's position).
    stop : float
        Stop time of each run, s.
    stream : file-like, optional
        Where to draw (default ``sys.stderr``).
    """

    def __init__(self, names: Sequence[str], stop: float, stream: Any = None) -> None:
        self.stop = max(float(stop), 1e-9)
        self.t = dict.fromkeys(names, 0.0)
        self.lock = threading.Lock()
        self.bar = tqdm(
            total=self.stop * len(self.t),
            unit="s",
            unit_scale=False,
            bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s simulated [{elapsed}<{remaining}]",
            file=sys.stderr if stream is None else stream,
            leave=True,
        )

    def update(self, name: str, t: float) -> None:
        """Record that ``name`` has reached simulated time ``t``, s."""
        with self.lock:
            t = max(self.t.get(name, 0.0), min(float(t), self.stop))
            delta, self.t[name] = t - self.t.get(name, 0.0), t
            if delta > 0:
                self.bar.update(delta)

    def finish(self, name: str) -> None:
        """Mark ``name`` complete."""
        self.update(name, self.stop)

    def close(self) -> None:
        """End the bar's line."""
        self.bar.close()
