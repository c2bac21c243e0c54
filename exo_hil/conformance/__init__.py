"""Safety conformance suite: prove the drives keep their limits and react in time.

One set of checks (:data:`~exo_hil.conformance.model.CATALOG`) runs against whatever
drives answer on a bus -- the virtual exoskeleton in CI, real drives on the bench --
through ``exo-hil conformance`` or the pytest suite in ``tests/conformance``.
"""

from exo_hil.conformance.context import SuiteSettings
from exo_hil.conformance.harness import Harness
from exo_hil.conformance.model import CATALOG, CheckResult, CheckSpec, Status, SuiteResult
from exo_hil.conformance.suite import (
    MOVING_IDS,
    READ_ONLY_IDS,
    VIRTUAL_INTERFACES,
    ConformanceFailure,
    run_suite,
    select,
)

__all__ = [
    "CATALOG",
    "MOVING_IDS",
    "READ_ONLY_IDS",
    "VIRTUAL_INTERFACES",
    "CheckResult",
    "CheckSpec",
    "ConformanceFailure",
    "Harness",
    "Status",
    "SuiteResult",
    "SuiteSettings",
    "run_suite",
    "select",
]
