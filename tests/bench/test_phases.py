"""``bench --phases`` (pipeline.bench.phases): the step's kernels called alone move nothing, the table, and what it
refuses before any work."""
import pytest

from pipeline.bench import phases, run
from pipeline.bench.against import same_state
from tests.bench.helpers import bench_args, hex_bench_scene


def _sim(args, law=None):
    """The bench Simulation of a 400-disc hex scene, with the paper's law or ``law`` (a ContactLaw)."""
    from pipeline.dem import Simulation
    from stages.common import contact_law, simulation_kwargs
    cfg = run.bench_config(args)
    sc = hex_bench_scene(20)
    law = law or contact_law(cfg, local_damping=cfg.biaxial.local_damping)
    sim = Simulation(sc["positions"], sc["radii"], sc["cell"], law=law, velocities=sc["velocities"],
                     spins=sc["spins"], contacts=sc["contacts"],
                     **{**simulation_kwargs(cfg), "track_energy": not args.no_energy})
    return sim, run.loading_control(cfg)


def _law(**kw):
    from pipeline.config import load_config
    c = load_config("configs/paper.yaml").contact
    from pipeline.dem import ContactLaw
    return ContactLaw(**{"kn": c.kn, "kt": c.kn * c.kt_over_kn, "friction": c.friction, **kw})


@pytest.mark.parametrize("variant", ["paper", "no energy", "all dashpots", "frictionless"])
def test_the_phase_calls_leave_the_run_as_it_was(variant):
    """Profiled rounds (each phase called at dt = 0, then the steps) end in the state, energy counters included,
    of a twin Simulation that only ran the steps: bit for bit, for the paper's build and for builds with other
    features (no energy counters; tangential and local damping on; no friction)."""
    args = bench_args("--phases", *(["--no-energy"] if variant == "no energy" else []))
    law = {"all dashpots": lambda: _law(normal_damping=0.1, tangential_damping=0.1, local_damping=0.1),
           "frictionless": lambda: _law(kt=0.0, friction=0.0, normal_damping=0.1)}.get(variant, lambda: None)()
    profiled, control = _sim(args, law)
    plain, _ = _sim(args, law)
    for sim in (profiled, plain):
        sim.run(20, control, record_every=20)  # compiled, and the list's first rebuilds behind
    runs = phases.time_phases({400: profiled}, control, steps=3, repeats=2)
    for _ in range(2):
        plain.run(3, control, record_every=3)
    assert same_state(profiled, plain)
    assert (profiled._energy == plain._energy).all() and profiled.step == plain.step
    assert set(runs[400]) == set(phases.PHASES) | {"step"}
    assert all(len(x) == 2 and min(x) > 0.0 for x in runs[400].values())


def test_the_phases_run_the_step_loops_own_machine_code(monkeypatch):
    """The phase loop calls each kernel with the types the step loop gives it, so numba reuses the step loop's
    compiled kernel and compiles no other: checked on a build compiled in this process (off the disk cache, where
    a loaded step loop leaves its callees' dispatchers empty)."""
    import dataclasses

    from pipeline.dem import kernels
    args = bench_args("--phases", "--no-energy")
    sim, control = _sim(args)
    fresh = kernels.build(dataclasses.replace(sim.features()), cache=False)
    monkeypatch.setattr(sim, "kernels", lambda: fresh)
    monkeypatch.setattr(phases, "_LOOPS", {})
    sim.run(5, control, record_every=5)
    g = fresh.run_block.py_func.__globals__
    names = ("drift", "max_displacement2_chunks", "forces_kick")
    compiled = {k: list(g[k].signatures) for k in names}
    assert all(len(s) == 1 for s in compiled.values())
    phases.time_phases({400: sim}, control, steps=2, repeats=1)
    assert {k: list(g[k].signatures) for k in names} == compiled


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
