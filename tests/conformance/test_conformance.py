"""The conformance suite as pytest tests: one test per check id, against the target.

See ``conftest.py`` for the target (virtual exoskeleton by default, real drives with
``EXOHIL_CONFORMANCE_BUS``).
"""

from __future__ import annotations

import pytest

from exo_hil.conformance import CATALOG, Status, SuiteResult

pytestmark = pytest.mark.conformance


@pytest.mark.parametrize("check_id", [c.id for c in CATALOG])
def test_check(conformance_run: SuiteResult, check_id: str) -> None:
    found = [r for r in conformance_run.results if r.id == check_id]
    if not found:
        pytest.skip(f"{check_id} not run (hardware without EXOHIL_CONFORMANCE_CONFIRM=1)")
    r = found[0]
    if r.status is Status.SKIP:
        pytest.skip(f"{check_id}: {r.detail}")
    assert r.status is Status.PASS, f"{check_id} ({r.function}) {r.title}: {r.summary()}"


def test_every_check_ran_against_the_virtual_drives(conformance_run: SuiteResult) -> None:
    if conformance_run.interface != "exovcan":
        pytest.skip("hardware target")
    assert [r.id for r in conformance_run.results] == [c.id for c in CATALOG]
    assert not [r.id for r in conformance_run.results if r.status is Status.SKIP]
