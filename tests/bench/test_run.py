"""The bench command's scene helpers: periodic tiling of a state, the Morton renumbering and the name of
the cached packing."""
import argparse

import numpy as np
import pytest

from pipeline import graph
from pipeline.bench import add_arguments, run
from pipeline.bench.run import permute_scene, tile_state
from pipeline.bench.scene import hex_scene
from pipeline.config import load_config
from pipeline.dem import ContactLaw, Simulation
from pipeline.dem.space import spatial_order
from pipeline.graph import REPO_ROOT

LAW = ContactLaw(kn=2.5e8, kt=6.25e7, friction=0.5, normal_damping=0.1)
KW = dict(density=2000.0, thickness=1.0, law=LAW, dt=1e-6)


def _state():
    pos, r, H = hex_scene(12, n_rows=12, seed=2)
    sim = Simulation(pos, r, H, **KW)
    rng = np.random.default_rng(1)
    st = sim.state()
    st["contact_spring"] = rng.normal(0, 5.0, st["contact_spring"].shape)
    c = dict(i=st["contact_i"], j=st["contact_j"], shift=st["contact_shift"], spring=st["contact_spring"])
    return Simulation(pos, r, H, contacts=c, **KW).state()


def test_tiling_keeps_the_medium():
    st = _state()
    sc = tile_state(st, 2, 3)
    big = Simulation(sc["positions"], sc["radii"], sc["cell"], velocities=sc["velocities"], spins=sc["spins"],
                     contacts=sc["contacts"], **KW)
    small = Simulation.from_state(st, **KW)
    mb, ms = big.measure(), small.measure()
    assert mb["n_contacts"] == 6 * ms["n_contacts"]
    np.testing.assert_allclose(mb["stress"], ms["stress"], rtol=1e-9, atol=1e-6 * abs(ms["stress"]).max())
    # every tiled spring found its pair: the tangential energy is 6 x the original
    assert mb["elastic_tangential"] > 0
    np.testing.assert_allclose(mb["elastic_tangential"], 6 * ms["elastic_tangential"], rtol=1e-9)


def test_morton_renumbering_is_a_permutation_and_keeps_the_physics():
    st = _state()
    sc = tile_state(st, 2, 2)
    order = spatial_order(sc["positions"], sc["cell"])
    assert np.array_equal(np.sort(order), np.arange(len(order)))
    ps = permute_scene(sc, order)
    a = Simulation(sc["positions"], sc["radii"], sc["cell"], contacts=sc["contacts"], **KW).measure()
    b = Simulation(ps["positions"], ps["radii"], ps["cell"], contacts=ps["contacts"], **KW).measure()
    assert a["n_contacts"] == b["n_contacts"]
    np.testing.assert_allclose(a["stress"], b["stress"], rtol=1e-9)
    np.testing.assert_allclose(a["elastic_tangential"], b["elastic_tangential"], rtol=1e-9)


def test_arguments():
    p = argparse.ArgumentParser()
    add_arguments(p)
    a = p.parse_args(["--particles", "16000", "--steps", "10", "--threads", "2", "--json", "--vs-lammps"])
    assert (a.particles, a.steps, a.threads, a.json, a.vs_lammps) == (16000, 10, 2, True, True)
    assert (a.repeats, a.no_energy) == (3, False)  # best of three, with the pipeline's energy counters
    a = p.parse_args(["--repeats", "5", "--no-energy"])
    assert (a.repeats, a.no_energy) == (5, True)


def test_packing_cache_name_follows_config_and_code(monkeypatch):
    """The cached packing's name carries a hash of the config and of the packing stages' code."""
    cfg = load_config(REPO_ROOT / "configs" / "paper.yaml")
    base = run._packing_fingerprint(cfg)
    assert len(base) == 10 and base == run._packing_fingerprint(cfg)  # deterministic
    other = cfg.model_copy(update={"scene": cfg.scene.model_copy(update={"seed": cfg.scene.seed + 1})})
    assert run._packing_fingerprint(other) != base
    real = graph.code_hashes
    monkeypatch.setattr(graph, "code_hashes", lambda s: {**real(s), "pipeline/dem/contact.py": "edited"})
    assert run._packing_fingerprint(cfg) != base


def test_prefetch_switch_picks_the_build(monkeypatch):
    """--prefetch on / off pin the scene's build with or without prefetch; auto keeps the size rule."""
    from pipeline.dem import kernels
    pos, r, H = hex_scene(6, n_rows=6)
    tags = {}
    for rule in (10**9, 1):  # the size rule says off, then on
        monkeypatch.setattr(kernels, "PREFETCH_MIN_PARTICLES", rule)
        for choice in ("auto", "on", "off"):
            sim = Simulation(pos, r, H, **KW)
            run.choose_prefetch(sim, choice)
            tags[rule, choice] = sim.features().tag
    assert tags == {(10**9, "auto"): "F1D1E1P0M0S0", (10**9, "on"): "F1D1E1P0M1S0", (10**9, "off"): "F1D1E1P0M0S0",
                    (1, "auto"): "F1D1E1P0M1S0", (1, "on"): "F1D1E1P0M1S0", (1, "off"): "F1D1E1P0M0S0"}


def test_prefetch_with_specialisation_is_refused_before_any_work(capsys):
    p = argparse.ArgumentParser()
    add_arguments(p)
    assert run.main(p.parse_args(["--specialisation", "--prefetch", "on", "--particles", "16"])) == 2
    assert "--prefetch cannot be combined with --specialisation" in capsys.readouterr().err


@pytest.mark.parametrize("option, value, said", [
    ("--repeats", "0", "0 must be at least 1"), ("--steps", "-5", "-5 must be at least 1"),
    ("--threads", "0", "0 must be at least 1"), ("--particles", "5", "5 must be at least 16"),
    ("--warmup", "-1", "-1 must be at least 0"), ("--steps", "ten", "'ten' is not a whole number"),
    ("--skin", "0", "0 must be a finite number > 0"), ("--skin", "nan", "nan must be a finite number > 0")])
def test_a_bad_number_is_refused_by_the_parser_with_exit_2(capsys, option, value, said):
    p = argparse.ArgumentParser()
    add_arguments(p)
    with pytest.raises(SystemExit) as stop:
        p.parse_args([option, value])
    assert stop.value.code == 2
    assert f"argument {option}: {said}" in capsys.readouterr().err


def test_a_missing_config_and_too_many_threads_are_refused_before_any_work(capsys):
    import numba
    p = argparse.ArgumentParser()
    add_arguments(p)
    assert run.main(p.parse_args(["--config", "no-such.yaml"])) == 2
    assert "no config file no-such.yaml (--config)" in capsys.readouterr().err
    assert run.main(p.parse_args(["--threads", str(numba.config.NUMBA_NUM_THREADS + 1)])) == 2
    assert "is more than this machine's" in capsys.readouterr().err


def test_against_loads_the_engine_of_a_revision_as_its_own_package(tmp_path, monkeypatch):
    """--against REV imports REV's pipeline/dem under a package of its own (here HEAD's, which is the
    committed engine): the same source files, a different module, nothing compiled yet."""
    from pipeline.bench import against
    import pipeline.dem
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    mod = against.engine_at("HEAD")
    assert mod.__name__.startswith("dem_at_") and mod is not pipeline.dem
    assert mod.Simulation is not pipeline.dem.Simulation
    committed = against._git("show", "HEAD:pipeline/dem/contact.py")
    assert (tmp_path / "dem-bench").exists()
    assert open(mod.contact.__file__).read() == committed


def test_against_refuses_an_unknown_revision_and_other_modes(capsys):
    from pipeline.bench import against
    with pytest.raises(ValueError, match="git knows no commit 'no-such-rev'"):
        against.engine_at("no-such-rev")
    p = argparse.ArgumentParser()
    add_arguments(p)
    assert run.main(p.parse_args(["--against", "HEAD", "--vs-lammps"])) == 2
    assert "--against cannot be combined" in capsys.readouterr().err


def test_skin_option_overrides_the_configs_skin_for_both_codes():
    p = argparse.ArgumentParser()
    add_arguments(p)
    base = load_config(REPO_ROOT / "configs" / "paper.yaml")
    cfg = run.bench_config(p.parse_args(["--skin", "0.03"]))
    assert cfg.integration.skin_ratio == 0.03 != base.integration.skin_ratio
    assert cfg.integration.model_dump(exclude={"skin_ratio"}) == base.integration.model_dump(exclude={"skin_ratio"})
    assert cfg.scene == base.scene and cfg.contact == base.contact
    assert run.bench_config(p.parse_args([])).integration.skin_ratio == base.integration.skin_ratio


def test_a_bad_skin_is_refused_before_any_work(capsys):
    p = argparse.ArgumentParser()
    add_arguments(p)
    assert run.main(p.parse_args(["--skin", "3", "--particles", "16"])) == 2  # past the config's bound
    err = capsys.readouterr().err
    assert "--skin 3.0" in err and "less than or equal to 2" in err, err


class TestPruneBenchCache:
    """The bench cache keeps the most recently used packings of each config and size, and engines."""

    @staticmethod
    def _touch(path, age_s, is_dir=False):
        import os
        import time
        if is_dir:
            path.mkdir(parents=True)
            (path / "f.py").write_text("x")
        else:
            path.write_bytes(b"nc")
        t = time.time() - age_s
        os.utime(path, (t, t))

    def test_keeps_the_newest_of_each_size_and_engine_and_their_compiled_code(self, tmp_path):
        root, nroot = tmp_path / "dem-bench", tmp_path / "numba"
        root.mkdir()
        nroot.mkdir()
        for k, age in enumerate([30, 10, 20]):  # three packings of 1000 discs, one of 9000, another config's
            self._touch(root / f"paper_consolidation_1000_{k:010x}.nc", age)
        self._touch(root / f"paper_consolidation_9000_{9:010x}.nc", 99)
        self._touch(root / f"smoke_consolidation_1000_{7:010x}.nc", 99)
        self._touch(root / "notes.txt", 999)  # not the cache's: left alone
        shas = [f"{k:x}" * 40 for k in range(1, 7)]
        for k, sha in enumerate(shas):  # six engines, the first the newest
            self._touch(root / "engines" / sha, 10 * k, is_dir=True)
            self._touch(nroot / f"dem_at_{sha[:12]}-0123456789", 10 * k, is_dir=True)
        self._touch(nroot / f"dem_at_{shas[-1][:12]}_{'e' * 40}", 0, is_dir=True)  # numba's own naming, evicted
        self._touch(nroot / "pipeline.dem-0123456789", 999, is_dir=True)  # this engine's: not the bench's
        gone = run.prune_bench_cache(root, str(nroot))
        left = sorted(p.name for p in root.iterdir())
        assert left == ["engines", "notes.txt", f"paper_consolidation_1000_{1:010x}.nc",
                        f"paper_consolidation_1000_{2:010x}.nc", f"paper_consolidation_9000_{9:010x}.nc",
                        f"smoke_consolidation_1000_{7:010x}.nc"]
        assert sorted(p.name for p in (root / "engines").iterdir()) == sorted(shas[:run.KEEP_ENGINES])
        assert sorted(p.name for p in nroot.iterdir()) == sorted(
            [f"dem_at_{s[:12]}-0123456789" for s in shas[:run.KEEP_ENGINES]] + ["pipeline.dem-0123456789"])
        assert len(gone) == 1 + 2 * (len(shas) - run.KEEP_ENGINES) + 1

    def test_an_engine_in_use_is_marked_and_kept(self, tmp_path, monkeypatch):
        from pipeline.bench import against
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
        import os
        import time
        engines = tmp_path / "dem-bench" / "engines"
        head = against._git("rev-parse", "HEAD").strip()
        against.engine_at("HEAD")  # its copy made, with what it compiled; then made the oldest
        compiled = next((engines / head).iterdir()) / "__pycache__" / "kernel.nbi"
        compiled.parent.mkdir(exist_ok=True)
        compiled.write_bytes(b"")
        os.utime(engines / head, (time.time() - 999,) * 2)
        for k in range(run.KEEP_ENGINES + 2):  # newer than HEAD's copy, without the mark of its use
            self._touch(engines / (f"{k + 1:x}" * 40), 1, is_dir=True)
        against.engine_at("HEAD")
        assert compiled.exists()
        assert len(list(engines.iterdir())) == run.KEEP_ENGINES

    @pytest.mark.parametrize("named", [False, True])
    def test_a_packing_about_to_be_read_is_marked_and_kept(self, tmp_path, monkeypatch, named):
        """The cached packing of this config and code, or (named) an older file of the cache that --packing names,
        is marked before the prune, which then cannot delete it however many newer ones there are."""
        from pipeline.config import load_config
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
        monkeypatch.setattr(run, "_state_from_dataset", lambda path: {"radii": np.ones(1000)})
        cfg = load_config("configs/paper.yaml")
        root = tmp_path / "dem-bench"
        root.mkdir()
        mine = root / f"paper_consolidation_1000_{'f' * 10 if named else run._packing_fingerprint(cfg)}.nc"
        self._touch(mine, 999)
        for k in range(run.KEEP_PACKINGS):  # newer ones of the same size, from other versions of the stages
            self._touch(root / f"paper_consolidation_1000_{k:010x}.nc", 1)
        st, how = run._consolidated_state(cfg, 1000, str(mine if named else tmp_path / "no-such.nc"), lambda m: None)
        assert mine.exists() and str(mine) in how
        assert len(list(root.glob("paper_consolidation_1000_*.nc"))) == run.KEEP_PACKINGS

    def test_a_missing_cache_is_nothing_to_prune(self, tmp_path):
        assert run.prune_bench_cache(tmp_path / "none", str(tmp_path / "none2")) == []
