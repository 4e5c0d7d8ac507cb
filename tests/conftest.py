import pytest

from hil.can.contract import Contract


@pytest.fixture(scope="session")
def contract() -> Contract:
    return Contract.load()
