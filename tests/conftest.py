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
