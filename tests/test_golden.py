"""The smoke run reproduces the committed golden artefacts exactly (``python -m pipeline bless`` to renew)."""
from pipeline.golden import GOLDEN, compare


def test_smoke_artefacts_match_the_references(smoke_results):
    diffs = compare(smoke_results[0] / "smoke", GOLDEN / "smoke")
    report = "\n".join(f"[{stage}] {line}" for stage, lines in diffs.items() for line in lines)
    assert not report, ("results differ from tests/golden/smoke (if the physics change is deliberate, run "
                        "`python -m pipeline bless` and commit):\n" + report)
