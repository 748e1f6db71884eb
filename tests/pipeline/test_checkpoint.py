"""pipeline.checkpoint: the stop signals (SIGINT, SIGTERM) as flags or exceptions, and the checkpoint file."""
import os
import signal

import numpy as np
import pytest

from pipeline import checkpoint
from pipeline.checkpoint import (Checkpointer, Terminated, graceful_interrupt, interrupt_requested, stop_signal,
                                 stop_signal_name, terminate_as_interrupt)


@pytest.fixture
def saved_handlers():
    """Every test here changes this process's handlers and the flag: put them back whatever happens."""
    old = {s: signal.getsignal(s) for s in checkpoint.STOP_SIGNALS}
    yield old
    for s, h in old.items():
        signal.signal(s, h)
    checkpoint._FLAG.update(signal=None, active=False)


class TestGracefulInterrupt:
    @pytest.mark.parametrize("signum", checkpoint.STOP_SIGNALS)
    def test_a_stop_signal_only_raises_the_flag(self, saved_handlers, signum):
        signal.signal(signal.SIGINT, signal.default_int_handler)
        with graceful_interrupt():
            assert not interrupt_requested()
            os.kill(os.getpid(), signum)  # delivered to this (main) thread before kill returns
            assert interrupt_requested()
            assert stop_signal(KeyboardInterrupt()) == signum
            assert stop_signal_name() == ("SIGTERM" if signum == signal.SIGTERM else "Ctrl-C")
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored

    def test_an_ignored_signal_stays_ignored(self, saved_handlers):
        """A shell's background job starts with SIGINT ignored; the stage must not take it over."""
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with graceful_interrupt():
            assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
            assert callable(signal.getsignal(signal.SIGTERM))  # the other one is still caught
            os.kill(os.getpid(), signal.SIGINT)
            assert not interrupt_requested()
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN

    def test_each_stage_starts_with_the_flag_down(self, saved_handlers):
        with graceful_interrupt():
            os.kill(os.getpid(), signal.SIGTERM)
        # after the stage: the exit code still knows the signal, but a stage run directly is not stopped by it
        assert stop_signal(KeyboardInterrupt()) == signal.SIGTERM and not interrupt_requested()
        with graceful_interrupt():
            assert not interrupt_requested()


class TestTerminateAsInterrupt:
    def test_sigterm_raises_terminated_and_names_itself(self, saved_handlers):
        with pytest.raises(Terminated) as info:
            with terminate_as_interrupt():
                os.kill(os.getpid(), signal.SIGTERM)
        assert isinstance(info.value, KeyboardInterrupt)  # every `except KeyboardInterrupt` cleans up for it too
        assert stop_signal(info.value) == signal.SIGTERM
        assert signal.getsignal(signal.SIGTERM) == saved_handlers[signal.SIGTERM]  # restored

    def test_a_plain_keyboard_interrupt_is_sigint(self, saved_handlers):
        with terminate_as_interrupt():
            assert stop_signal(KeyboardInterrupt()) == signal.SIGINT

    def test_a_checkpointing_stage_inside_flags_instead(self, saved_handlers):
        with terminate_as_interrupt():
            with graceful_interrupt():
                os.kill(os.getpid(), signal.SIGTERM)  # no exception: the stage reads the flag at its next chunk
                assert interrupt_requested()
            with pytest.raises(Terminated):  # after the stage, SIGTERM stops at once again
                os.kill(os.getpid(), signal.SIGTERM)


class TestHandlersAlwaysRestored:
    def test_a_signal_between_two_installs(self, saved_handlers, monkeypatch):
        """SIGTERM raising Terminated just after SIGINT's flag handler went in: both old handlers come back."""
        real = signal.signal

        def install_then_terminate(signum, handler):
            old = real(signum, handler)
            if signum == signal.SIGINT and handler is not signal.default_int_handler:
                raise Terminated()  # what terminate_as_interrupt's handler does at this point
            return old
        signal.signal(signal.SIGINT, signal.default_int_handler)
        monkeypatch.setattr(signal, "signal", install_then_terminate)
        with pytest.raises(Terminated):
            with graceful_interrupt():
                pass
        monkeypatch.undo()
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        assert signal.getsignal(signal.SIGTERM) == saved_handlers[signal.SIGTERM]

    def test_a_signal_between_two_restores(self, saved_handlers, monkeypatch):
        """Ctrl-C arriving as SIGINT's own handler comes back: SIGTERM's is restored too, then it is raised."""
        real = signal.signal
        signal.signal(signal.SIGINT, signal.default_int_handler)
        with pytest.raises(KeyboardInterrupt):
            with graceful_interrupt():
                def interrupt_before_restoring(signum, handler):
                    if handler is signal.default_int_handler:
                        monkeypatch.setattr(signal, "signal", real)
                        raise KeyboardInterrupt  # a pending SIGINT's handler, before this restore took place
                    return real(signum, handler)
                monkeypatch.setattr(signal, "signal", interrupt_before_restoring)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        assert signal.getsignal(signal.SIGTERM) == saved_handlers[signal.SIGTERM]

    def test_another_thread_neither_installs_nor_clears_the_flag(self, saved_handlers):
        import threading
        seen = {}

        def worker():
            with graceful_interrupt():
                seen["handler"] = signal.getsignal(signal.SIGTERM)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # as at a terminal (a background job ignores it)
        with graceful_interrupt():
            os.kill(os.getpid(), signal.SIGINT)  # the main thread's stage flagged a Ctrl-C
            mine = signal.getsignal(signal.SIGTERM)
            t = threading.Thread(target=worker)
            t.start()
            t.join()
            assert seen["handler"] is mine  # the thread installed nothing
            assert interrupt_requested() and stop_signal(KeyboardInterrupt()) == signal.SIGINT


class TestCheckpointer:
    def test_save_load_clear_round_trip(self, tmp_path):
        ck = Checkpointer(tmp_path / "c" / "stage.npz", every_steps=10)
        assert ck.load() is None
        state = {"state/x": np.arange(5.0), "loop/done": np.array(7)}
        ck.save(state)
        back = ck.load()
        assert back.keys() == state.keys()
        for k in state:
            np.testing.assert_array_equal(back[k], state[k])
            assert back[k].dtype == state[k].dtype
        ck.clear()
        assert ck.load() is None and not (tmp_path / "c" / "stage.npz").exists()

    def test_a_damaged_checkpoint_is_ignored(self, tmp_path):
        p = tmp_path / "stage.npz"
        ck = Checkpointer(p, every_steps=10)
        ck.save({"x": np.ones(1000)})
        p.write_bytes(p.read_bytes()[:300])  # truncated: the stage starts over instead of failing
        assert ck.load() is None
