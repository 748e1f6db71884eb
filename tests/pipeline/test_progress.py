"""Progress lines: a share and an ETA for work of known length, the budget for work that stops when it converges."""
import io

from pipeline.progress import Progress


def test_work_of_known_length_gets_a_share_and_an_eta():
    out = io.StringIO()
    p = Progress("biaxial", 1000, stream=out, interval=0.0)
    p(250)
    line = out.getvalue()
    assert "[biaxial]  25.0%  250/1000 steps" in line and "eta" in line


def test_a_step_budget_is_named_as_one_without_a_share_or_an_eta():
    out = io.StringIO()
    p = Progress("packing", 400_000, stream=out, interval=0.0, budget=True)
    p(500)
    line = out.getvalue()
    assert "[packing] 500 steps (stops at equilibrium, at most 400000)" in line
    assert "%" not in line and "eta" not in line
