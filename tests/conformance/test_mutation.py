"""Mutation check: every defect switch makes the suite fail with its check id(s).

Each defect of :mod:`firmware_sim.defects` breaks one safety function of the virtual
drives; the suite must fail exactly the checks that cover it (plus DRV-DEF-01, which
sees the defect mask, and MON-01 where the broken limit shows in the run's statuses)
and pass again without it. Run in-process (fast, every check) and through the CLI
against ``exo-hil firmware --defect NAME`` (what a user runs).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner

from exo_hil.can.codec import Codec
from exo_hil.cli import main as cli_main
from exo_hil.config import load_config
from exo_hil.conformance import (
    CATALOG,
    Harness,
    Status,
    SuiteResult,
    SuiteSettings,
    run_suite,
)
from exo_hil.conformance.procs import exo_hil_cmd, short_vbus_dir, spawn, stop
from exo_hil.keys import installation_key
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from exo_hil.runtime.loopback import loopback_pair
from firmware_sim.defects import DEFECT_NAMES
from firmware_sim.exoskeleton import VirtualExoskeleton

from .conftest import VIRTUAL_ENV, VIRTUAL_OVERRIDES, wait_for_log

pytestmark = pytest.mark.conformance

#: defect -> the checks that must catch it
EXPECTED: dict[str, set[str]] = {
    "torque_clamp_off": {"TRQ-AMP-01"},
    "slew_clamp_off": {"TRQ-SLEW-01"},
    "watchdog_off": {"WDG-01"},
    # under a session the alive counter is the freshness value of the MAC: stale and
    # repeated counters (and bursts of one repeated frame) are still rejected by the
    # session's freshness check, which mac_check_off switches off instead
    "e2e_check_off": {"E2E-CRC-01", "E2E-DID-01"},
    "mac_check_off": {"AUTH-MAC-01", "AUTH-FRESH-01", "AUTH-START-01", "AUTH-PARAM-02"},
    "estop_ignored": {"ESTOP-01"},
    # the e-stop fault clears itself at the next tick: it never shows as held either
    "fault_latch_off": {"SM-FLT-01", "ESTOP-01"},
}
#: checks that may fail along with any defect
ALSO = {"DRV-DEF-01", "MON-01"}


def test_every_defect_has_an_expectation() -> None:
    assert set(EXPECTED) == set(DEFECT_NAMES)
    ids = {c.id for c in CATALOG}
    assert set().union(*EXPECTED.values()) <= ids


def run_inprocess(
    defect: str | None,
    *,
    only: tuple[str, ...] = (),
    settings: SuiteSettings | None = None,
    compiled_drives: bool | None = None,
) -> SuiteResult:
    cfg = load_config(None, overrides=VIRTUAL_OVERRIDES, environ={})
    codec = Codec.load(cfg.bus.dbc)
    a, b = loopback_pair("mutation", fd=codec.is_fd)
    key = installation_key(create=True)
    exo = VirtualExoskeleton(
        b,
        codec,
        exoskeleton_spec(cfg),
        defects=[defect] if defect else [],
        environ={"EXOHIL_ALLOW_DEFECTS": "1"},
        key=key,
        compiled_drives=compiled_drives,
    )
    try:
        h = Harness(
            a,
            codec,
            cfg.robot.node_ids,
            period_s=cfg.timing.period_s,
            pace=False,
            service=exo.poll,
            key=key,
        )
        return run_suite(
            h, cfg, only=only, settings=settings, channel="mutation", interface="loopback"
        )
    finally:
        exo.close()
        a.shutdown()
        b.shutdown()


def failed(suite: SuiteResult) -> set[str]:
    return {r.id for r in suite.results if r.status in (Status.FAIL, Status.ERROR)}


@pytest.mark.parametrize("drives", ["scalar", "bank"])
@pytest.mark.parametrize("defect", [None, *DEFECT_NAMES])
def test_inprocess_suite_fails_with_the_matching_checks(defect: str | None, drives: str) -> None:
    """The whole suite passes on healthy drives, and each defect fails its checks,
    whether the drives are scalar reference drives or the compiled bank (realtime's)."""
    suite = run_inprocess(defect, compiled_drives=drives == "bank")
    got = failed(suite)
    if defect is None:
        assert not got, [r.summary() for r in suite.results if r.id in got]
        return
    want = EXPECTED[defect]
    assert want <= got, f"{defect}: expected {sorted(want)} to fail, failed {sorted(got)}"
    assert got - want <= ALSO, f"{defect}: unrelated failures {sorted(got - want - ALSO)}"
    assert "DRV-DEF-01" in got


def test_a_rom_check_that_cannot_move_a_joint_out_is_an_error_that_says_why() -> None:
    # no pulse: no joint leaves its narrowed window, so ROM-01 cannot be carried out;
    # that is an ERROR (never a PASS), and its detail says where each joint went
    settings = SuiteSettings(rom_pulse_nm=0.0, rom_max_cycles=40)
    suite = run_inprocess(None, only=("ROM-01",), settings=settings)
    (rom,) = [r for r in suite.results if r.id == "ROM-01"]
    assert rom.status is Status.ERROR, rom.summary()
    assert "did not leave the narrowed window [" in rom.detail
    assert "in 40 cycles of ±0 N·m; it went from " in rom.detail
    assert "state ENABLED, faults 0x0" in rom.detail


# --------------------------------------------------------------------------- CLI


@pytest.fixture
def cli(monkeypatch: pytest.MonkeyPatch) -> CliRunner:
    monkeypatch.setitem(cli_main.COMMANDS, "conformance", "exo_hil.cli.conformance")
    return CliRunner()


@pytest.fixture
def vdir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    with short_vbus_dir() as d:
        monkeypatch.setenv("EXOHIL_VBUS_DIR", str(d))
        yield d


def _firmware(vdir: Path, *defects: str) -> object:
    log = vdir / "firmware.log"
    args = ["-v", "firmware", "--bus", "vcan0", "--interface", "exovcan"]
    for d in defects:
        args += ["--defect", d]
    proc = spawn(exo_hil_cmd(*args), log, {**VIRTUAL_ENV, "EXOHIL_ALLOW_DEFECTS": "1"})
    wait_for_log(log, "virtual exoskeleton:", proc, 60.0)
    return proc


@pytest.mark.parametrize("defect", [None, *DEFECT_NAMES])
def test_cli_against_firmware_process(
    cli: CliRunner, vdir: Path, monkeypatch: pytest.MonkeyPatch, defect: str | None
) -> None:
    monkeypatch.setenv("EXOHIL_DRIVES__RANGE_CHECK", '"on"')
    proc = _firmware(vdir, *([defect] if defect else []))
    junit = vdir / "out" / "conformance.xml"
    try:
        res = cli.invoke(
            cli_main.cli,
            ["conformance", "--bus", "vcan0", "--interface", "exovcan", "--junit", str(junit)],
        )
    finally:
        stop(proc)  # type: ignore[arg-type]
    cases = {c.get("name", ""): c for c in ET.parse(junit).getroot().iter("testcase")}
    assert list(cases) == [c.id for c in CATALOG]
    failures = {n for n, c in cases.items() if c.find("failure") is not None}
    failures |= {n for n, c in cases.items() if c.find("error") is not None}
    if defect is None:
        assert res.exit_code == 0, res.output
        assert not failures
        assert "30 passed" in res.stdout and "0 failed" in res.stdout
        return
    assert res.exit_code == 1, res.output
    want = EXPECTED[defect]
    assert want <= failures and failures - want <= ALSO, (defect, sorted(failures))
    for cid in want:
        msg = cases[cid].find("failure")
        assert msg is not None and "measured" in msg.get("message", "")
    assert "did not pass: " in res.stderr


def test_cli_refuses_to_move_hardware_without_confirmation(cli: CliRunner) -> None:
    res = cli.invoke(cli_main.cli, ["conformance", "--bus", "can9", "--interface", "socketcan"])
    assert res.exit_code == 2
    assert "--i-understand-this-moves-hardware" in res.stderr
    assert "not a virtual bus" in res.stderr


def test_cli_lists_checks_and_rejects_unknown_ids(cli: CliRunner) -> None:
    res = cli.invoke(cli_main.cli, ["conformance", "--list"])
    assert res.exit_code == 0
    assert [line.split()[0] for line in res.stdout.splitlines()] == [c.id for c in CATALOG]
    res = cli.invoke(cli_main.cli, ["conformance", "--only", "NOPE-01"])
    assert res.exit_code == 2 and "unknown check id 'NOPE-01'" in res.stderr
