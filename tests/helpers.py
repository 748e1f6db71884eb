"""Helpers shared by tests that start the pipeline as a child process."""
import threading
from contextlib import contextmanager


@contextmanager
def sigint_as_at_a_terminal():
    """SIGINT caught and unblocked in this process while it starts a child, so that the child starts with SIGINT at
    its default and Python installs its KeyboardInterrupt handler, as under a terminal.  A child inherits an ignored
    SIGINT: a shell starts background jobs (``cmd &``) with SIGINT ignored, and a Python started so leaves it
    ignored, so a test run from such a job would otherwise see Ctrl-C do nothing."""
    import signal
    old = signal.getsignal(signal.SIGINT)
    if old is None or threading.current_thread() is not threading.main_thread():  # set outside Python / not ours
        yield
        return
    signal.signal(signal.SIGINT, signal.default_int_handler)  # caught here -> SIG_DFL after exec
    blocked = signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        signal.signal(signal.SIGINT, old)
