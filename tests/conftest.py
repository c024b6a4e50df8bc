"""Suite-wide settings: BLAS on one thread per test process.

`pytest -n auto` already runs one process per core; OpenBLAS threads on top of that only
oversubscribe the cores (small matrices everywhere: GP fits, filters, factor graphs).
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from threadpoolctl import threadpool_limits


@pytest.fixture(autouse=True, scope="session")
def _single_thread_blas() -> Iterator[None]:
    with threadpool_limits(limits=1, user_api="blas"):
        yield


_FIRST = ("tests/scenario/", "tests/integration/")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Scenario and integration tests (the long ones, seconds each) first: under ``-n auto``
    they then start at once on every worker and the short unit tests fill the gaps, instead of
    one long test running alone at the end."""
    def rank(item: pytest.Item) -> int:
        path = item.nodeid
        return next((i for i, prefix in enumerate(_FIRST) if path.startswith(prefix)),
                    len(_FIRST))
    items.sort(key=rank)  # stable: the files' own order within each group
