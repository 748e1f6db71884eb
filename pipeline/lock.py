"""One writer per results folder: an advisory file lock (fcntl) around ``all`` and ``run``."""
from __future__ import annotations

import fcntl
import os
import sys
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def folder_lock(folder: Path, wait: bool = True):
    """Hold ``folder/.lock``; a second holder waits (saying so) or, with wait=False, raises."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / ".lock"
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            if not wait:
                raise RuntimeError(f"{folder} is locked by pid {holder}; wait for it to finish") from None
            print(f"waiting for {folder} (locked by pid {holder}) ...", file=sys.stderr, flush=True)
            fcntl.flock(f, fcntl.LOCK_EX)
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        try:
            yield
        finally:
            f.seek(0)
            f.truncate()
            fcntl.flock(f, fcntl.LOCK_UN)
