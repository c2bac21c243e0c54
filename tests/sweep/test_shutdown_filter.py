"""The sweep drops asyncio's report of a Dask timeout nobody waited for, and only it."""

from __future__ import annotations

import asyncio
import gc
import logging

import pytest

from exo_hil.sweep.runner import ShutdownTimeoutFilter


def _record(msg: str, exc: BaseException | None) -> logging.LogRecord:
    info = (type(exc), exc, None) if exc is not None else None
    return logging.LogRecord("asyncio", logging.ERROR, __file__, 1, msg, (), info)


def test_a_never_retrieved_timeout_is_dropped_and_other_records_pass() -> None:
    f = ShutdownTimeoutFilter()
    never = "Future exception was never retrieved\nfuture: <Future finished>"
    assert not f.filter(_record(never, TimeoutError("Timeout")))
    assert not f.filter(_record(never, asyncio.TimeoutError("Timeout")))
    # another exception never retrieved is a real problem: it stays
    assert f.filter(_record(never, ValueError("bad row")))
    # a timeout reported otherwise stays too
    assert f.filter(_record("Task exception was never retrieved", TimeoutError("Timeout")))
    assert f.filter(_record("Exception in callback", TimeoutError("Timeout")))
    assert f.filter(_record(never, None))


def test_the_filter_catches_what_asyncio_really_logs(caplog: pytest.LogCaptureFixture) -> None:
    """The record asyncio writes when a future holding a timeout is collected."""
    logger = logging.getLogger("asyncio")
    kept = list(logger.filters)  # an earlier sweep in this process installed the filter
    for other in kept:
        logger.removeFilter(other)
    loop = asyncio.new_event_loop()
    try:
        for filtered in (False, True):
            caplog.clear()
            if filtered:
                logger.addFilter(flt := ShutdownTimeoutFilter())
            try:
                fut = loop.create_future()
                fut.set_exception(TimeoutError("Timeout"))
                del fut
                gc.collect()
            finally:
                if filtered:
                    logger.removeFilter(flt)
            logged = [r for r in caplog.records if r.name == "asyncio"]
            assert len(logged) == (0 if filtered else 1), logged
            if not filtered:
                assert str(logged[0].msg).startswith("Future exception was never retrieved")
    finally:
        loop.close()
        for other in kept:
            logger.addFilter(other)
