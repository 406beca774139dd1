"""Fixtures shared by all test levels."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from services.runtime.config import RuntimeConfig
from tests import support


@pytest.fixture(scope="module")
def router_endpoint() -> Iterator[str]:
    """A real Zenoh router process on a free loopback port (one per test module)."""
    with support.router() as endpoint:
        yield endpoint


@pytest.fixture
def runtime(router_endpoint: str) -> RuntimeConfig:
    """Runtime settings that connect to this module's router."""
    return support.runtime_for(router_endpoint)


@pytest.fixture
def shared_data() -> support.Path:
    """`../shared/data`, or a skip with the reason when the folder is absent."""
    if not support.SHARED_DATA.is_dir():
        pytest.skip(f"shared data folder {support.SHARED_DATA} is absent")
    return support.SHARED_DATA
