"""Helpers shared by tests that start the pipeline as a child process."""
import signal
import threading
from contextlib import contextmanager

#: the handler each stop signal gets in this process while a child starts: SIGINT caught (-> SIG_DFL after exec,
#: where Python installs its KeyboardInterrupt handler), SIGTERM at its default
_AS_AT_A_TERMINAL = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}


@contextmanager
def stop_signals_as_at_a_terminal():
    """SIGINT and SIGTERM neither ignored nor blocked in this process while it starts a child, so that the child
    starts with both as under a terminal.  A child inherits ignored signals: a shell starts background jobs
    (``cmd &``) with SIGINT ignored, and a Python started so leaves it ignored, so a test run from such a job would
    otherwise see Ctrl-C do nothing."""
    old = {s: signal.getsignal(s) for s in _AS_AT_A_TERMINAL}
    if None in old.values() or threading.current_thread() is not threading.main_thread():  # not ours to change
        yield
        return
    for s, handler in _AS_AT_A_TERMINAL.items():
        if old[s] == signal.SIG_IGN or s == signal.SIGINT:
            signal.signal(s, handler)
    blocked = signal.pthread_sigmask(signal.SIG_UNBLOCK, list(_AS_AT_A_TERMINAL))
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        for s, handler in old.items():
            signal.signal(s, handler)
