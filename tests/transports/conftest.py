from __future__ import annotations

from collections.abc import Iterator

import pytest

from transports.virtual import open_channels


@pytest.fixture(autouse=True)
def no_leaked_virtual_channels() -> Iterator[None]:
    """Fail a test that leaves virtual endpoints open (python-can's conftest does the same)."""
    before = set(open_channels())
    yield
    leaked = set(open_channels()) - before
    assert not leaked, f"virtual channels left open: {sorted(leaked)}"
