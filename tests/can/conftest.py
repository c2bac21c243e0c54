"""Shared fixtures of the CAN tests."""

from __future__ import annotations

import pytest

from exo_hil.can.codec import Codec


@pytest.fixture(scope="session")
def fd_codec() -> Codec:
    return Codec.load("exo.dbc")


@pytest.fixture(scope="session")
def classic_codec() -> Codec:
    return Codec.load("exo_classic.dbc")


@pytest.fixture(scope="session", params=["exo.dbc", "exo_classic.dbc"])
def codec(request: pytest.FixtureRequest) -> Codec:
    return Codec.load(request.param)
