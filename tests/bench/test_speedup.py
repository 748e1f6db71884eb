"""``bench --speedup`` (pipeline.bench.speedup): both thread counts run the same steps in one process, and
what it refuses before any work."""
import numba
import numpy as np
import pytest

from pipeline.bench import run, speedup
from pipeline.bench.scene import hex_scene
from tests.bench.helpers import bench_args, hex_bench_scene


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")
def test_both_thread_counts_run_the_same_steps_and_end_in_the_same_state(monkeypatch):
    monkeypatch.setattr(speedup, "build_scene", lambda cfg, n, packing, sort, log: (hex_bench_scene(92), "hex"))
    res = speedup.bench_speedup(bench_args("--speedup", "--threads", "2", "--particles", str(92 * 92), "--steps", "4",
                                           "--warmup", "2", "--repeats", "3"))
    assert res["particles"] == 92 * 92
    assert (res["serial_threads"], res["threads"]) == (1, 2)
    assert "P0" in res["serial_build"] and "P1" in res["build"]  # the serial build against the parallel one
    assert len(res["serial_ms_per_step_runs"]) == len(res["ms_per_step_runs"]) == 3
    assert res["serial_ms_per_step"] == min(res["serial_ms_per_step_runs"])
    assert res["ms_per_step"] == min(res["ms_per_step_runs"])
    assert res["speedup"] == pytest.approx(res["serial_ms_per_step"] / res["ms_per_step"])
    ratios = np.array(res["serial_ms_per_step_runs"]) / np.array(res["ms_per_step_runs"])
    assert res["speedup_median"] == pytest.approx(np.median(ratios))
    for key in ("serial", "parallel"):  # the host's speed changing during the run, as a ratio of the same steps
        prefix = "serial_" if key == "serial" else ""
        runs = res[prefix + "ms_per_step_runs"]
        assert res[key + "_spread"] == pytest.approx(max(runs) / min(runs)) and res[key + "_spread"] >= 1
    assert res["identical_state"] is True  # 1 and 2 threads, 14 steps each, bit for bit
    assert res["timed_steps"] == 12 and 0 <= res["split_moves"] <= 12  # at most one move of the split a step
    for key in ("serial", "parallel"):  # what each segment had of the machine, a figure per round
        use, steal = np.array(res[key + "_cpu_use_runs"]), res[key + "_steal_share_runs"]
        assert use.shape == (3,) and len(steal) == 3 and np.all(use > 0)
        assert all(x is None for x in steal) or all(x >= 0 for x in steal)  # None where /proc/stat is not there


@pytest.mark.parametrize("serial_runs, noted", [([2.0, 2.1, 2.05], False), ([2.0, 3.0, 2.1], True)])
def test_a_host_whose_speed_moved_is_said_so(capsys, serial_runs, noted):
    res = {"particles": 64000, "scene": "s", "repeats": 3, "steps": 200, "clock": "wall clock", "threads": 2,
           "serial_ms_per_step": min(serial_runs), "serial_ms_per_step_runs": serial_runs, "ms_per_step": 1.2,
           "ms_per_step_runs": [1.2, 1.25, 1.22], "serial_cpu_use_runs": [1.0] * 3, "parallel_cpu_use_runs": [2.0] * 3,
           "serial_steal_share_runs": [None] * 3, "parallel_steal_share_runs": [None] * 3, "split_moves": 0,
           "timed_steps": 600, "speedup": 1.0, "speedup_median": 1.0, "identical_state": True,
           "serial_spread": max(serial_runs) / min(serial_runs), "parallel_spread": 1.25 / 1.2}
    speedup.print_speedup(res)
    out = capsys.readouterr().out
    assert f"1 thread {max(serial_runs) / min(serial_runs):.2f} x, 2 threads 1.04 x" in out
    assert ("the host's speed changed during the run" in out) == noted


def test_host_counters_read_the_steal_ticks_of_the_cpu_line(tmp_path):
    import os

    from pipeline.bench.against import host_counters
    stat = tmp_path / "stat"
    hz = os.sysconf("SC_CLK_TCK")
    stat.write_text(f"cpu  4172997 0 309933 2787928 7746 0 4450 {3 * hz} 0 0\ncpu0 1 2 3 4 5 6 7 8 9 10\n")
    cpu, steal = host_counters(str(stat))
    assert steal == 3.0 and cpu > 0  # seconds: 3 s of ticks
    assert np.isnan(host_counters(str(tmp_path / "missing"))[1])
    stat.write_text("intr 1 2 3\n")  # no cpu line first: unknown, not a wrong number
    assert np.isnan(host_counters(str(stat))[1])


def test_alternate_hands_each_segment_its_counters_increase():
    from pipeline.bench.against import alternate

    class Sim:
        def run(self, steps, control, record_every):
            pass

    counts = iter(range(100))
    samples = {"a": [], "b": []}
    alternate({"a": Sim(), "b": Sim()}, None, 1, 3, clock=lambda: 0.0, probe=lambda: (next(counts), 0.0),
              samples=samples)
    # each segment reads the probe before and after: consecutive counts, so an increase of 1 per segment
    assert samples == {"a": [(1, 0.0)] * 3, "b": [(1, 0.0)] * 3}


@pytest.mark.parametrize("threads, particles, smallest", [(2, 4000, 16000), (2, 8191, 16000), (4, 16000, 36000)])
def test_too_few_discs_for_the_threads_is_refused_before_any_work(monkeypatch, threads, particles, smallest):
    monkeypatch.setattr(speedup, "build_scene", lambda *a, **k: pytest.fail("built a scene"))
    with pytest.raises(ValueError, match=f"{particles} discs are too few .* give --particles {smallest} or more"):
        speedup.bench_speedup(bench_args("--speedup", "--threads", str(threads), "--particles", str(particles)))


def test_more_threads_than_numba_has_is_refused_before_any_work(monkeypatch):
    monkeypatch.setattr(speedup, "build_scene", lambda *a, **k: pytest.fail("built a scene"))
    t = numba.config.NUMBA_NUM_THREADS + 1
    with pytest.raises(ValueError, match=f"numba has only {t - 1} threads here"):
        speedup.bench_speedup(bench_args("--speedup", "--threads", str(t), "--particles", str(t * 4096)))


@pytest.mark.parametrize("extra, code, message", [
    (["--threads", "1"], 1, "give --threads 2 or more"),
    (["--threads", "2", "--vs-lammps"], 2, "--speedup cannot be combined with --vs-lammps"),
    (["--threads", "2", "--scaling"], 2, "--scaling and --speedup are separate measurements"),
])
def test_refused_before_any_work(capsys, monkeypatch, extra, code, message):
    monkeypatch.setattr(speedup, "build_scene", lambda *a, **k: pytest.fail("built a scene"))
    assert run.main(bench_args("--speedup", *extra)) == code
    assert message in capsys.readouterr().err


def test_same_state_tells_one_step_apart():
    from pipeline.bench.against import same_state
    from pipeline.dem import CellControl, ContactLaw, Simulation
    pos, r, H = hex_scene(8, n_rows=8, seed=1)
    law = ContactLaw(kn=2.5e8, kt=6.25e7, friction=0.5, normal_damping=0.1)
    a, b = (Simulation(pos, r, H, density=2000.0, thickness=1.0, law=law, dt=1e-6) for _ in range(2))
    assert same_state(a, b)
    ctrl = CellControl(mode=("stress", "strain"), strain_rate=(0.0, 1.0), target_stress=(1e5, 0.0))
    b.run(1, ctrl, record_every=1)
    assert not same_state(a, b)
