"""The stage graph as declared in stages/__init__.py: what each stage's cache key reads."""
import pytest

from pathlib import Path

from pipeline.config import load_config
from stages import STAGES, STUDIES

PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"

BY_NAME = {s.name: s for s in STAGES + STUDIES}


@pytest.mark.parametrize("field, value", [("integration.max_dt_fraction", 0.6),
                                          ("integration.allow_unstable_dt", True),
                                          ("integration.allow_unstable_servo", True)])
def test_the_validation_limits_key_no_stage_but_the_stability_study(field, value):
    """Only the config's validation reads the limits: a looser one re-runs nothing; the stability study reports
    what the validator accepts, so it does re-run."""
    base, looser = load_config(PAPER), load_config(PAPER, [f"{field}={value}"])
    for name in ("packing", "consolidation", "biaxial"):
        assert BY_NAME[name].config_sections(base) == BY_NAME[name].config_sections(looser), name
    assert BY_NAME["study_stability"].config_sections(base) != BY_NAME["study_stability"].config_sections(looser)
    other_skin = load_config(PAPER, ["integration.skin_ratio=0.05"])  # a field the stages read does key them
    assert BY_NAME["biaxial"].config_sections(base) != BY_NAME["biaxial"].config_sections(other_skin)
