"""Checkpoints for exact restart, and a clean Ctrl-C.

A long stage saves its loop state (engine state, records so far, loop counters) as a flat
mapping of arrays, atomically, every ``execution.checkpoint_every_steps`` steps.  The file
name carries the stage's cache key, so a checkpoint is only ever resumed by the very same
computation; since the engine restarts bit for bit, a resumed run writes the same artefact
as an uninterrupted one.  The checkpoint is deleted once the artefact is written.

Ctrl-C (SIGINT) only raises a flag; the stage loop sees it at its next chunk boundary,
writes a checkpoint and raises :class:`Interrupted`.
"""
from __future__ import annotations

import io
import signal
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from pipeline.artefacts import atomic_write_bytes


class Interrupted(KeyboardInterrupt):
    """Raised after a checkpoint was written in response to Ctrl-C."""


_FLAG = {"set": False}


@contextmanager
def graceful_interrupt():
    """Turn SIGINT into a flag for the duration (main thread only)."""
    def handler(signum, frame):
        _FLAG["set"] = True
    try:
        old = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread: leave Ctrl-C as it is
        yield
        return
    _FLAG["set"] = False
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def interrupt_requested() -> bool:
    return _FLAG["set"]


class Checkpointer:
    """Save and load one stage's loop state: ``{name: ndarray}``."""

    def __init__(self, path: str | Path | None, every_steps: int):
        self.path = Path(path) if path else None
        self.every_steps = int(every_steps)

    def load(self) -> dict[str, np.ndarray] | None:
        if self.path is None or not self.path.is_file():
            return None
        try:
            with np.load(self.path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except Exception:  # a damaged checkpoint is ignored: the stage starts over
            return None

    def save(self, data: dict[str, np.ndarray]) -> None:
        if self.path is None:
            return
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in data.items()})
        atomic_write_bytes(self.path, buf.getvalue(), fault_tag="checkpoint")

    def clear(self) -> None:
        if self.path is not None and self.path.is_file():
            self.path.unlink()


def flatten(prefix: str, d: dict) -> dict[str, np.ndarray]:
    return {f"{prefix}/{k}": np.asarray(v) for k, v in d.items()}


def unflatten(prefix: str, flat: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    n = len(prefix) + 1
    return {k[n:]: v for k, v in flat.items() if k.startswith(prefix + "/")}
