import pytest

from .helpers import dense_packing


@pytest.fixture(scope="session")
def packing():
    """A dense frictionless 100-disc packing at 2.5 MPa, returned as a state dict (copy before mutating)."""
    return dense_packing(100).state()
