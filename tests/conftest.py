import pytest

import hil.startup  # noqa: F401  (before python-can: its optional MF4 import, asammdf + pandas, is ~25 s in the VM)
from hil.can.contract import Contract


@pytest.fixture(scope="session")
def contract() -> Contract:
    return Contract.load()


# The longest tests (real-time runs of 10-45 s of wall clock, the envelope's 25 s module fixture) go to the workers
# first, longest first: started last, as their file names sort, the 45 s run left the other worker idle for half a
# minute at the end (the unit suite 117 -> 98 s on 2 cores)
SLOW_FIRST = (
    "test_two_processes.py::test_the_free_running_upshift",
    "test_envelope.py",
    "test_two_processes.py",
    "test_campaign.py",
    "test_adaptation.py",
)


def _slow_rank(item: pytest.Item) -> int:
    return next((i for i, name in enumerate(SLOW_FIRST) if name in item.nodeid), len(SLOW_FIRST))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    items.sort(key=_slow_rank)  # stable, and the same order on every xdist worker
