"""Checkpoints for exact restart, and a clean Ctrl-C.

A long stage saves its loop state (engine state, records so far, loop counters) as a flat
mapping of arrays, atomically, every ``execution.checkpoint_every_steps`` steps.  The file
name carries the stage's cache key, so a checkpoint is only ever resumed by the very same
computation; since the engine restarts bit for bit, a resumed run writes the same artefact
as an uninterrupted one.  The checkpoint is deleted once the artefact is written.

Ctrl-C (SIGINT) or SIGTERM (``kill``, a batch scheduler's time limit) only raises a flag; the
stage loop sees it at its next chunk boundary, writes a checkpoint and raises
:class:`Interrupted`.  A signal the process was started with ignored (SIGINT in a shell's
background job, ``cmd &``) stays ignored, as Python itself leaves it.
"""
from __future__ import annotations

import io
import signal
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from pipeline.artefacts import atomic_write_bytes


class Interrupted(KeyboardInterrupt):
    """Raised after a checkpoint was written in response to Ctrl-C or SIGTERM."""


class Terminated(KeyboardInterrupt):
    """SIGTERM outside a stage that takes checkpoints: stop at once, like Ctrl-C."""


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)  # Ctrl-C; kill, and a batch scheduler's time limit
_FLAG = {"signal": None}


def _install(handlers: dict) -> dict:
    """Install ``{signum: handler}`` where the signal is not ignored; returns the old handlers (main thread only:
    elsewhere signal.signal raises ValueError and nothing changes)."""
    old = {}
    try:
        for signum, handler in handlers.items():
            current = signal.getsignal(signum)
            # a background job's ignored signal stays ignored; a handler set outside Python could not be put back
            if current is not None and current != signal.SIG_IGN:
                old[signum] = signal.signal(signum, handler)
    except ValueError:
        pass
    return old


def _restore(old: dict) -> None:
    for signum, handler in old.items():
        signal.signal(signum, handler)


@contextmanager
def graceful_interrupt():
    """Turn SIGINT and SIGTERM into a flag for the duration (see :func:`_install`)."""
    def handler(signum, frame):
        _FLAG["signal"] = signum
    _FLAG["signal"] = None
    old = _install({s: handler for s in STOP_SIGNALS})
    try:
        yield
    finally:
        _restore(old)


@contextmanager
def terminate_as_interrupt():
    """SIGTERM raises :class:`Terminated` for the duration, as SIGINT raises KeyboardInterrupt, so that a run
    stopped by ``kill`` or a scheduler stops as a Ctrl-C does: the stage that was running leaves nothing."""
    def handler(signum, frame):
        raise Terminated()
    _FLAG["signal"] = None
    old = _install({signal.SIGTERM: handler})
    try:
        yield
    finally:
        _restore(old)


def interrupt_requested() -> bool:
    return _FLAG["signal"] is not None


def stop_signal_name() -> str:
    """"Ctrl-C" or "SIGTERM": what a checkpointing stage flagged (for messages)."""
    return "SIGTERM" if _FLAG["signal"] == signal.SIGTERM else "Ctrl-C"


def stop_signal(exc: KeyboardInterrupt) -> int:
    """The signal that stopped the run: the one a checkpointing stage flagged, SIGTERM for :class:`Terminated`,
    else SIGINT."""
    if _FLAG["signal"] is not None:
        return int(_FLAG["signal"])
    return int(signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)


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
