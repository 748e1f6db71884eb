"""Rate-limited progress lines with an ETA for long stages (to stderr, never to artefacts)."""
from __future__ import annotations

import sys
import time


class Progress:
    """``p = Progress("biaxial", total); p(done)`` prints at most every ``interval`` seconds.

    ``budget=True``: ``total`` is a limit the work may stop well short of (steps until equilibrium), so the line
    gives the steps done and the budget, not a share of it or an ETA that would overstate the time left.
    """

    def __init__(self, label: str, total: float, unit: str = "steps", interval: float = 5.0, stream=None,
                 budget: bool = False):
        self.label, self.total, self.unit, self.interval = label, float(total), unit, interval
        self.budget = budget
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()
        self.last = -1e9

    def __call__(self, done: float, total: float | None = None, note: str = "") -> None:
        if total is not None:
            self.total = float(total)
        now = time.perf_counter()
        if now - self.last < self.interval and done < self.total:
            return
        self.last = now
        elapsed = now - self.t0
        if self.budget:
            print(f"  [{self.label}] {int(done)} {self.unit} (stops at equilibrium, at most {int(self.total)})  "
                  f"elapsed {elapsed:6.1f} s {note}", file=self.stream, flush=True)
            return
        frac = min(done / self.total, 1.0) if self.total > 0 else 1.0
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        print(f"  [{self.label}] {frac:6.1%}  {done:.4g}/{self.total:.4g} {self.unit}  "
              f"elapsed {elapsed:6.1f} s  eta {eta:6.1f} s {note}", file=self.stream, flush=True)
