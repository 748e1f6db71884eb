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
    assert res["identical_state"] is True  # 1 and 2 threads, 14 steps each, bit for bit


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
