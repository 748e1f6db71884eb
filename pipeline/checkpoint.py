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
import threading
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from pipeline.artefacts import atomic_write_bytes


class Interrupted(KeyboardInterrupt):
    """Raised after a checkpoint was written in response to Ctrl-C or SIGTERM."""


class Terminated(KeyboardInterrupt):
    """SIGTERM outside a stage that takes checkpoints: stop now, like Ctrl-C."""


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)  # Ctrl-C; kill, and a batch scheduler's time limit
_FLAG = {"signal": None, "active": False}  # the stop signal seen; whether a stage is reading it now


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _install(handlers: dict, old: dict) -> None:
    """Install ``{signum: handler}`` where the signal is not ignored, recording each old handler in ``old`` before
    it is replaced, so that a signal arriving halfway still leaves ``old`` complete for :func:`_restore`."""
    for signum, handler in handlers.items():
        current = signal.getsignal(signum)
        # a background job's ignored signal stays ignored; a handler set outside Python could not be put back
        if current is not None and current != signal.SIG_IGN:
            old[signum] = current
            signal.signal(signum, handler)


def _restore(old: dict) -> None:
    """Put every old handler back, even if a signal's handler raises on the way (that exception goes on after)."""
    error = None
    pending = list(old.items())
    while pending:
        try:
            while pending:
                signal.signal(*pending[0])  # again if interrupted after it: the same handler, no harm
                pending.pop(0)
        except KeyboardInterrupt as exc:  # a stop signal's handler raised here: finish, then raise it
            error = error or exc
    if error is not None:
        raise error


@contextmanager
def graceful_interrupt():
    """Turn SIGINT and SIGTERM into a flag for the duration (main thread only; see :func:`_install`)."""
    def handler(signum, frame):
        _FLAG["signal"] = signum
    old: dict = {}
    was_active = _FLAG["active"]
    try:
        if _main_thread():  # elsewhere a signal can be neither handled nor flagged: leave the flag alone
            _FLAG["signal"] = None
            _FLAG["active"] = True
            _install({s: handler for s in STOP_SIGNALS}, old)
        yield
    finally:
        if _main_thread():
            _FLAG["active"] = was_active
        _restore(old)


@contextmanager
def terminate_as_interrupt():
    """SIGTERM raises :class:`Terminated` for the duration, as SIGINT raises KeyboardInterrupt, so that a run
    stopped by ``kill`` or a scheduler stops as a Ctrl-C does: the stage that was running leaves nothing (at the
    next Python line: a compiled engine call finishes first)."""
    def handler(signum, frame):
        raise Terminated()
    old: dict = {}
    try:
        if _main_thread():
            _FLAG["signal"] = None
            _install({signal.SIGTERM: handler}, old)
        yield
    finally:
        _restore(old)


def interrupt_requested() -> bool:
    """A stop signal came while a :func:`graceful_interrupt` is on (a stage's loop reads this between chunks; outside
    one, a signal has raised already, and an old flag must not stop a stage called directly)."""
    return _FLAG["active"] and _FLAG["signal"] is not None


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
