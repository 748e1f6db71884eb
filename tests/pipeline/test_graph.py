"""Cache keys invalidate exactly what they should; a crash never leaves a stage falsely fresh."""
import json

import numpy as np
import pytest
import xarray as xr

from pipeline.artefacts import SCHEMA_VERSION, ArtefactError, var
from pipeline.config import build_config
from pipeline.graph import Graph, Stage, StageOutput

CALLS: list[str] = []


def compute_a(cfg, inputs):
    CALLS.append("a")
    ds = xr.Dataset({"x": var(("n",), np.arange(3.0) * cfg.scene.seed, "m", "a value")})
    return StageOutput(ds, {"seed": cfg.scene.seed})


def compute_b(cfg, inputs):
    CALLS.append("b")
    ds = xr.Dataset({"y": var(("n",), inputs["a"].x.values + cfg.slip.beta_deg, "m", "b value")})
    return StageOutput(ds, {}, files={"fig.txt": b"figure"})


def compute_b_formats(cfg, inputs):
    """compute_b whose files follow figures.formats (as the figures stage's do)."""
    CALLS.append("b")
    ds = xr.Dataset({"y": var(("n",), inputs["a"].x.values + cfg.slip.beta_deg, "m", "b value")})
    return StageOutput(ds, {}, files={f"fig.{f}": f"figure {cfg.slip.beta_deg}".encode() for f in cfg.figures.formats})


def compute_c(cfg, inputs):
    CALLS.append("c")
    ds = xr.Dataset({"z": var((), cfg.figures.dpi, "1", "c value")})
    return StageOutput(ds, {})


def compute_a_with_a_warning(cfg, inputs):
    out = compute_a(cfg, inputs)
    return StageOutput(out.dataset, out.metrics, warnings=["the window holds the peak"])


def explode(cfg, inputs):
    raise RuntimeError("boom")


def compute_a_ctrl_c_at_its_end(cfg, inputs, checkpoint):
    """compute_a for a stage that takes checkpoints, Ctrl-C arriving as it finishes (the flag, not an exception)."""
    import os
    import signal
    os.kill(os.getpid(), signal.SIGINT)
    return compute_a(cfg, inputs)


@pytest.fixture
def scene(tmp_path):
    code = {k: tmp_path / f"code_{k}.py" for k in "abc"}
    for k, p in code.items():
        p.write_text(f"# {k}\n")
    stages = [
        Stage("a", "first", ("scene",), (), "tests.pipeline.test_graph:compute_a", (str(code["a"]),)),
        Stage("b", "second", ("slip",), ("a",), "tests.pipeline.test_graph:compute_b", (str(code["b"]),),
              extra_folder="figs"),
        Stage("c", "independent of a", ("figures",), (), "tests.pipeline.test_graph:compute_c", (str(code["c"]),)),
    ]

    def make(**sections):
        data = {"name": "t", **sections}
        return Graph(stages, build_config(data), tmp_path / "results", log=lambda m: None)

    CALLS.clear()
    return make, code


def run_all(g):
    for name in g.order:
        g.run(name)


class TestFreshness:
    def test_second_run_executes_nothing(self, scene):
        make, _ = scene
        g = make()
        run_all(g)
        assert CALLS == ["a", "b", "c"]
        CALLS.clear()
        run_all(make())
        assert CALLS == []
        assert all(make().status(n)[0] == "fresh" for n in "abc")

    def test_config_change_names_the_field_and_reruns_downstream_only(self, scene):
        make, _ = scene
        run_all(make())
        CALLS.clear()
        g = make(scene={"seed": 7})
        state, reasons = g.status("a")
        assert state == "stale" and any("scene.seed" in r for r in reasons)
        assert g.status("c")[0] == "fresh"
        run_all(g)
        assert CALLS == ["a", "b"]

    def test_downstream_section_change_leaves_upstream_alone(self, scene):
        make, _ = scene
        run_all(make())
        CALLS.clear()
        run_all(make(slip={"beta_deg": 30.0}))
        assert CALLS == ["b"]

    def test_upstream_code_change_reruns_downstream_not_siblings(self, scene):
        make, code = scene
        run_all(make())
        CALLS.clear()
        code["a"].write_text("# a, edited comment\n")
        g = make()
        assert any("code" in r and "code_a.py" in r for r in g.status("a")[1])
        run_all(g)
        # a's artefact records its code version, so its hash changes and b follows; c does not
        assert CALLS == ["a", "b"]

    def test_code_change_invalidates_its_stage(self, scene):
        make, code = scene
        run_all(make())
        CALLS.clear()
        code["b"].write_text("# b v2\n")
        run_all(make())
        assert CALLS == ["b"]

    def test_a_forced_fresh_stage_says_so(self, scene):
        make, _ = scene
        run_all(make())
        g = make()
        said = []
        g.log = said.append
        g.run("a", force=True)
        assert said[0] == "[a] fresh: forced (--force) -> running"

    def test_modified_artefact_is_detected_and_rerun(self, scene):
        make, _ = scene
        g = make()
        run_all(g)
        p = g.artefact_path("a")
        p.write_bytes(p.read_bytes()[:-10])
        state, reasons = make().status("a")
        assert state == "stale" and "hash mismatch" in reasons[0]
        CALLS.clear()
        run_all(make())
        assert CALLS == ["a"]


class TestOutputs:
    def test_a_deleted_or_edited_extra_file_makes_its_stage_stale(self, scene):
        make, _ = scene
        g = make()
        run_all(g)
        fig = g.extra_path("b") / "fig.txt"
        fig.unlink()
        assert g.status("b") == ("stale", ["file figs/fig.txt is missing"])
        CALLS.clear()
        run_all(make())
        assert CALLS == ["b"] and fig.read_bytes() == b"figure"
        fig.write_bytes(b"edited")
        assert g.status("b") == ("stale", ["file figs/fig.txt was modified"])

    def test_a_deleted_or_damaged_metrics_file_makes_its_stage_stale(self, scene):
        make, _ = scene
        g = make()
        run_all(g)
        m = g.metrics_path("b")
        m.unlink()
        assert g.status("b") == ("stale", ["metrics file b.metrics.json is missing"])
        m.write_text('{"a": 1')
        assert g.status("b") == ("stale", ["metrics file b.metrics.json is unreadable"])
        with pytest.raises(ArtefactError, match="metrics file b.metrics.json is unreadable: .* re-runs b"):
            g.metrics()
        CALLS.clear()
        run_all(make())
        assert CALLS == ["b"] and json.loads(m.read_text()) == g.metrics()["b"]
        m.write_text('{"a": 2}')  # another run's numbers (git checkout): not checked, the stage stays fresh
        assert g.status("b") == ("fresh", [])

    def test_files_of_an_earlier_config_are_removed(self, tmp_path):
        stages = [Stage("a", "first", ("scene",), (), "tests.pipeline.test_graph:compute_a", ()),
                  Stage("b", "files per format", ("slip", "figures"), ("a",),
                        "tests.pipeline.test_graph:compute_b_formats", (), extra_folder="figs")]
        def graph(**sections):
            return Graph(stages, build_config({"name": "t", **sections}), tmp_path / "results", log=lambda m: None)
        run_all(graph())
        folder = graph().extra_path("b")
        assert sorted(p.name for p in folder.iterdir()) == ["fig.pdf", "fig.png"]
        (folder / "notes.txt").write_text("the user's own")  # not the stage's: stays
        run_all(graph(slip={"beta_deg": 30.0}, figures={"formats": ["png"]}))
        assert sorted(p.name for p in folder.iterdir()) == ["fig.png", "notes.txt"]  # no pdf of beta = 45 left
        assert (folder / "fig.png").read_bytes() == b"figure 30.0"

    def test_artefact_attributes_are_self_describing(self, scene):
        make, _ = scene
        g = make()
        run_all(g)
        with xr.open_dataset(g.artefact_path("b")) as ds:
            assert ds.attrs["schema_version"] == SCHEMA_VERSION and ds.attrs["stage"] == "b"
            assert json.loads(ds.attrs["config"]) == {"slip": g.config.model_dump(mode="json")["slip"]}
            assert set(json.loads(ds.attrs["upstream_sha256"])) == {"a"}
            assert ds.attrs["code_version"].startswith("0.1.0+code.")
        assert (g.folder / "figs" / "fig.txt").read_bytes() == b"figure"
        assert json.loads(g.metrics_path("a").read_text())["seed"] == 1

    def test_a_stages_warnings_are_logged_as_it_finishes(self, scene, tmp_path):
        make, code = scene
        said = []
        stage = Stage("a", "first", ("scene",), (), "tests.pipeline.test_graph:compute_a_with_a_warning",
                      (str(code["a"]),))
        g = Graph([stage], make().config, tmp_path / "results", log=said.append)
        g.run("a")
        assert said[-2:] == ["  [a] WARNING: the window holds the peak", f"[a] wrote {g.artefact_path('a')} in "
                             + said[-1].rsplit(" in ", 1)[1]]

    def test_failed_stage_leaves_no_artefact_and_no_stamp(self, scene, tmp_path):
        make, code = scene
        g = make()
        bad = Stage("a", "first", ("scene",), (), "tests.pipeline.test_graph:explode", (str(code["a"]),))
        g2 = Graph([bad], g.config, tmp_path / "results", log=lambda m: None)
        with pytest.raises(RuntimeError, match="boom"):
            g2.run("a")
        assert not g2.artefact_path("a").exists() and not g2.stamp_path("a").exists()
        assert not list(g2.folder.glob(".*.tmp"))

    @pytest.mark.parametrize("target, said", [("a", "it was the last stage asked for"),
                                              ("b", "the stages after it were not run")])
    def test_ctrl_c_as_a_checkpointing_stage_finishes(self, scene, tmp_path, target, said):
        """It is written, and the run stops there, saying what was left undone."""
        import signal

        from pipeline.checkpoint import Interrupted
        make, code = scene
        stages = [Stage("a", "first", ("scene",), (), "tests.pipeline.test_graph:compute_a_ctrl_c_at_its_end",
                        (str(code["a"]),)),
                  Stage("b", "second", ("slip",), ("a",), "tests.pipeline.test_graph:compute_b", (str(code["b"]),))]
        g = Graph(stages, make().config, tmp_path / "results", log=lambda m: None)
        old = signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            with pytest.raises(Interrupted, match=f"Ctrl-C as \\[a\\] finished: it was written, {said}"):
                g.run(target)
        finally:
            signal.signal(signal.SIGINT, old)
        assert g.status("a")[0] == "fresh" and CALLS == ["a"]  # b never ran

    def test_input_declared_out_of_order_is_refused(self, scene):
        make, code = scene
        cfg = make().config
        with pytest.raises(ValueError, match="not declared before"):
            Graph([Stage("b", "", (), ("a",), "x:y", ())], cfg)


def shared_graphs(scene, tmp_path):
    """A run of the scene with a shared cache, and other(name, **sections): a graph of another config on it."""
    make, _ = scene
    shared = tmp_path / "shared"
    g1 = make()
    g1.shared_cache = shared
    run_all(g1)

    def other(name, **sections):
        return Graph(list(g1.stages.values()), build_config({"name": name, **sections}), tmp_path / "results",
                     log=lambda m: None, shared_cache=shared)
    return g1, other, shared


class TestSharedCache:
    def test_a_second_config_reuses_stages_with_equal_keys(self, scene, tmp_path):
        g1, other, _ = shared_graphs(scene, tmp_path)
        CALLS.clear()
        # another results folder, only slip differs: a and c are copied, b recomputed
        g2 = other("t2", slip={"beta_deg": 30.0})
        run_all(g2)
        assert CALLS == ["b"]
        assert g2.artefact_path("a").read_bytes() == g1.artefact_path("a").read_bytes()
        assert all(g2.status(n)[0] == "fresh" for n in "abc")


class TestSharedCacheFiles:
    """The shared cache (sweeps) carries a stage's own extra files, checked, and nothing else."""

    def test_only_the_stages_files_travel(self, scene, tmp_path):
        g1, other, _ = shared_graphs(scene, tmp_path)
        (g1.extra_path("b") / "notes.txt").write_text("the user's own")
        g2 = other("t2")
        CALLS.clear()
        run_all(g2)
        assert CALLS == []  # all three copied
        assert sorted(p.name for p in g2.extra_path("b").iterdir()) == ["fig.txt"]
        assert g2.status("b") == ("fresh", [])

    def test_a_damaged_file_in_the_cache_is_recomputed_not_copied(self, scene, tmp_path):
        g1, other, shared = shared_graphs(scene, tmp_path)
        (entry,) = (shared / "b").iterdir()
        (entry / "extra" / "fig.txt").write_bytes(b"damaged")
        g2 = other("t2")
        CALLS.clear()
        run_all(g2)
        assert CALLS == ["b"] and (g2.extra_path("b") / "fig.txt").read_bytes() == b"figure"

    def test_a_damaged_metrics_file_in_the_cache_is_recomputed_not_copied(self, scene, tmp_path):
        g1, other, shared = shared_graphs(scene, tmp_path)
        (entry,) = (shared / "b").iterdir()
        (entry / "metrics.json").write_text('{"a": 1')
        g2 = other("t2")
        CALLS.clear()
        run_all(g2)
        assert CALLS == ["b"] and g2.status("b") == ("fresh", [])

    def test_an_entry_that_does_not_list_its_files_is_recomputed(self, scene, tmp_path):
        g1, other, shared = shared_graphs(scene, tmp_path)
        (entry,) = (shared / "b").iterdir()
        stamp = json.loads((entry / "stamp.json").read_text())
        del stamp["files"]  # as the entries of older versions
        (entry / "stamp.json").write_text(json.dumps(stamp))
        g2 = other("t2")
        CALLS.clear()
        run_all(g2)
        assert CALLS == ["b"] and g2.status("b") == ("fresh", [])
        assert "files" in json.loads((entry / "stamp.json").read_text())  # the entry is renewed
        CALLS.clear()
        run_all(other("t3"))
        assert CALLS == []
