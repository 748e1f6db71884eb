"""``bench --numbering`` (pipeline.bench.numbering): the two numberings of one scene, in one process, and what it
refuses before any work."""
import numpy as np
import pytest

from pipeline.bench import numbering, run
from tests.bench.helpers import bench_args, hex_bench_scene


def test_both_numberings_run_the_same_scene_for_the_same_steps(monkeypatch):
    seen = []

    def permute(sc, order):
        seen.append(order)
        return run.permute_scene(sc, order)

    monkeypatch.setattr(numbering, "build_scene", lambda cfg, n, packing, sort, log: (hex_bench_scene(20), "hex"))
    monkeypatch.setattr(numbering, "permute_scene", permute)
    res = numbering.bench_numbering(bench_args("--numbering", "--steps", "3", "--warmup", "2", "--repeats", "3"))
    assert res["particles"] == 400 and res["steps_run"] == [2 + 3 * 3] * 2
    morton, rand = seen
    assert sorted(morton) == sorted(rand) == list(range(400))  # two permutations of the same discs
    assert not np.array_equal(morton, rand)
    assert len(res["ms_per_step_runs"]) == len(res["random_ms_per_step_runs"]) == 3
    assert res["ratio_random"] == pytest.approx(res["random_ms_per_step"] / res["ms_per_step"])
    ratios = np.array(res["random_ms_per_step_runs"]) / np.array(res["ms_per_step_runs"])
    assert res["ratio_random_median"] == pytest.approx(np.median(ratios))


@pytest.mark.parametrize("extra, code, message", [
    (["--no-sort"], 1, "--numbering sets the numbering itself"),
    (["--vs-lammps"], 2, "--numbering cannot be combined with --vs-lammps"),
    (["--speedup", "--threads", "2"], 2, "--speedup and --numbering are separate measurements"),
])
def test_refused_before_any_work(capsys, monkeypatch, extra, code, message):
    monkeypatch.setattr(numbering, "build_scene", lambda *a, **k: pytest.fail("built a scene"))
    assert run.main(bench_args("--numbering", *extra)) == code
    assert message in capsys.readouterr().err
