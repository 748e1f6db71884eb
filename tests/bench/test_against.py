"""pipeline/bench/against.py: alternate, the in-process comparison every two-engine or two-scene bench uses."""
import pytest

from pipeline.bench.against import alternate


class _Sim:
    def __init__(self, label, calls):
        self.label, self.calls = label, calls

    def run(self, steps, control, *, record_every):
        assert record_every == steps
        self.calls.append((self.label, steps))


def test_every_simulation_runs_every_round_and_the_first_takes_turns():
    calls = []
    sims = {x: _Sim(x, calls) for x in "abc"}
    ticks = iter(range(1000))
    runs = alternate(sims, None, 5, 4, clock=lambda: next(ticks) * 1e-3)  # each call 1 ms on this clock
    assert [c[0] for c in calls] == list("abc" "bca" "cab" "abc")
    assert all(steps == 5 for _, steps in calls)
    assert set(runs) == set("abc")
    for x in "abc":  # ms per step, one entry per round
        assert runs[x] == pytest.approx([1e3 * 1e-3 / 5] * 4)
