"""``bench --scaling`` (pipeline.bench.scaling): the size list, the rounds and the table's arithmetic."""
import argparse
import time

import numpy as np
import pytest

from pipeline.bench import add_arguments, run
from pipeline.bench.scaling import parse_sizes, summarise, time_rounds
from pipeline.bench.scene import hex_scene
from pipeline.dem import CellControl, ContactLaw, Simulation

LAW = ContactLaw(kn=2.5e8, kt=6.25e7, friction=0.5, normal_damping=0.1)


class TestParseSizes:
    def test_keeps_the_order_given(self):
        assert parse_sizes("4000,1000, 16000") == [4000, 1000, 16000]

    @pytest.mark.parametrize("text, message", [
        ("1000,x", "comma-separated list of disc counts"),
        (",", "names no size"),
        ("1000,1", "at least 2 discs"),
        ("4000,4000", "names a size twice"),
    ])
    def test_refuses_what_it_cannot_time(self, text, message):
        with pytest.raises(ValueError, match=message):
            parse_sizes(text)


class TestTimeRounds:
    def test_every_size_runs_every_round_and_lammps_follows_it(self):
        sims = {}
        for side in (6, 10):
            pos, r, H = hex_scene(side, n_rows=side, seed=side, overlap=0.01)
            sim = Simulation(pos, r, H, density=2000.0, thickness=1.0, law=LAW, dt=1e-6)
            sim.threads = 1
            sims[sim.n_particles] = sim
        ctrl = CellControl(mode=("stress", "strain"), strain_rate=(0.0, 1.0), target_stress=(1e5, 0.0),
                           servo_gain=0.1, max_strain_rate=10.0)
        order = []
        runs = time_rounds(sims, ctrl, steps=3, repeats=2, clock=time.thread_time,
                           lammps=lambda n: order.append(n) or 0.5)  # 0.5 ms per step
        assert order == [36, 100, 36, 100]  # each size, then its LAMMPS run, in every round
        for n, sim in sims.items():
            assert sim.step == 6
            assert len(runs[n]["ours"]) == len(runs[n]["wall"]) == 2
            assert all(np.isfinite(x) and x > 0 for x in runs[n]["ours"] + runs[n]["wall"])
            assert runs[n]["lammps"] == [0.5e6 / n] * 2  # ns per particle-step from ms per step


class TestSummarise:
    WORK = {n: dict(pairs_per_disc=2.3, rebuilds_per_1000_steps=1.0, engine_bytes_per_disc=600.0, scene="s")
            for n in (1000, 4000, 16000)}

    def test_spread_is_the_largest_best_over_the_smallest(self):
        runs = {1000: dict(ours=[40.0, 34.0, 36.0], wall=[41.0, 35.0, 37.0], lammps=[]),
                4000: dict(ours=[33.0, 31.0, 35.0], wall=[34.0, 32.0, 36.0], lammps=[]),
                16000: dict(ours=[45.0, 43.4, 44.0], wall=[46.0, 44.0, 45.0], lammps=[])}
        res = summarise(runs, self.WORK)
        rows = {r["particles"]: r for r in res["sizes"]}
        assert [r["particles"] for r in res["sizes"]] == [1000, 4000, 16000]
        assert rows[4000]["ns_per_particle_step"] == 31.0 and rows[4000]["of_smallest"] == 1.0
        assert rows[16000]["of_smallest"] == pytest.approx(43.4 / 31.0)
        assert rows[1000]["ns_per_particle_step_median"] == 36.0
        assert res["spread"] == pytest.approx(43.4 / 31.0)
        assert res["spread_median"] == pytest.approx(44.0 / 33.0)
        assert "lammps_spread" not in res and "ratio" not in rows[1000]

    def test_lammps_columns_compare_wall_clocks(self):
        runs = {1000: dict(ours=[30.0], wall=[32.0], lammps=[90.0, 88.0]),
                4000: dict(ours=[31.0], wall=[33.0], lammps=[99.0, 96.8])}
        res = summarise(runs, self.WORK)
        rows = {r["particles"]: r for r in res["sizes"]}
        assert rows[1000]["ratio"] == pytest.approx(32.0 / 88.0)  # our wall clock, not our CPU time
        assert rows[4000]["lammps_of_smallest"] == pytest.approx(96.8 / 88.0)
        assert res["lammps_spread"] == pytest.approx(96.8 / 88.0)


class TestCommandLine:
    def _main(self, argv):
        p = argparse.ArgumentParser()
        add_arguments(p)
        return run.main(p.parse_args(argv))

    def test_bad_sizes_are_refused_before_any_work(self, capsys):
        # the config does not exist: a run that got as far as loading it would fail with another message
        assert self._main(["--scaling", "--sizes", "4000,0", "--config", "no-such.yaml"]) == 2
        assert "--sizes: every size needs at least 2 discs (got 0)" in capsys.readouterr().err

    def test_other_modes_and_stray_sizes_are_refused(self, capsys):
        assert self._main(["--scaling", "--specialisation"]) == 2
        assert "--scaling and --specialisation are separate measurements" in capsys.readouterr().err
        assert self._main(["--sizes", "1000,4000"]) == 2
        assert "--sizes is for --scaling" in capsys.readouterr().err
