"""``bench --phases`` (pipeline.bench.phases): the step's kernels called alone move nothing, the table, and what it
refuses before any work."""
import pytest

from pipeline.bench import phases, run
from pipeline.bench.against import same_state
from tests.bench.helpers import bench_args, hex_bench_scene


def _sim(args):
    from pipeline.dem import Simulation
    cfg = run.bench_config(args)
    return run.bench_simulation(Simulation, cfg, hex_bench_scene(20), args), run.loading_control(cfg)


def test_the_phase_calls_leave_the_run_as_it_was():
    """Profiled rounds (each phase called at dt = 0, then the steps) end in the state, energy counters included,
    of a twin Simulation that only ran the steps: bit for bit."""
    args = bench_args("--phases")
    profiled, control = _sim(args)
    plain, _ = _sim(args)
    for sim in (profiled, plain):
        sim.run(20, control, record_every=20)  # compiled, and the list's first rebuilds behind
    runs = phases.time_phases({400: profiled}, control, steps=3, repeats=2)
    for _ in range(2):
        plain.run(3, control, record_every=3)
    assert same_state(profiled, plain)
    assert (profiled._energy == plain._energy).all() and profiled.step == plain.step
    assert set(runs[400]) == set(phases.PHASES) | {"step"}
    assert all(len(x) == 2 and min(x) > 0.0 for x in runs[400].values())


def test_the_table(monkeypatch, capsys):
    scene = hex_bench_scene(20)
    monkeypatch.setattr(phases, "build_scene", lambda cfg, n, packing, sort, log: (scene, "hex"))
    res = phases.bench_phases(bench_args("--phases", "--sizes", "400", "--steps", "2", "--warmup", "2",
                                         "--repeats", "3"))
    (row,) = res["sizes"]
    assert row["particles"] == 400 and res["threads"] == 1 and res["clock"] == "thread CPU time"
    for p in phases.PHASES + ("step",):
        assert len(row[p]["runs"]) == 3 and row[p]["best"] == min(row[p]["runs"])
    assert row["every_step_best_sum"] == pytest.approx(row["drift"]["best"] + row["forces and kick"]["best"])
    phases.print_phases(res)
    out = capsys.readouterr().out
    assert "| 400 |" in out and "forces and kick" in out


@pytest.mark.parametrize("extra, message", [
    (["--threads", "2"], "--phases times the serial build"),
    (["--vs-lammps"], "--phases cannot be combined with --vs-lammps"),
    (["--scaling"], "--scaling and --phases are separate measurements"),
])
def test_refused_before_any_work(capsys, monkeypatch, extra, message):
    monkeypatch.setattr(phases, "build_scene", lambda *a, **k: pytest.fail("built a scene"))
    assert run.main(bench_args("--phases", *extra)) == 2
    assert message in capsys.readouterr().err
