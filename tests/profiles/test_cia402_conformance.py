"""The conformance suite on CiA 402 drives: it passes on the healthy virtual drives,
reports the E2E checks as not applicable (never as passed), and every defect switch
makes it fail (the mutation check), in process and through ``exo-hil conformance``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from exo_hil.can.codec import Codec
from exo_hil.cli.main import cli
from exo_hil.config import load_config
from exo_hil.conformance import Harness, Status, SuiteResult, run_suite
from exo_hil.conformance.checks_e2e import E2E_CHECKS
from exo_hil.profiles import AUTH_CHECK_IDS, drive_profile
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from exo_hil.runtime.loopback import loopback_pair
from firmware_sim.defects import DEFECT_NAMES
from firmware_sim.profiles.cia402 import Cia402Exoskeleton

pytestmark = [pytest.mark.conformance, pytest.mark.timeout(300)]
OVERRIDES = {"drives.range_check": "on"}
#: defect -> the checks that must catch it on CiA 402 drives (E2E and authentication:
#: not applicable, so e2e_check_off and mac_check_off show only in the defect mask,
#: 0x2000)
EXPECTED: dict[str, set[str]] = {
    "torque_clamp_off": {"TRQ-AMP-01"},
    "slew_clamp_off": {"TRQ-SLEW-01"},
    "watchdog_off": {"WDG-01"},
    "e2e_check_off": set(),
    "mac_check_off": set(),
    "estop_ignored": {"ESTOP-01"},
    "fault_latch_off": {"SM-FLT-01", "ESTOP-01"},
}
ALSO = {"DRV-DEF-01", "MON-01"}


def run_inprocess(defect: str | None) -> SuiteResult:
    cfg = load_config("cia402", overrides=OVERRIDES, environ={})
    a, b = loopback_pair("cia402-mutation", fd=False)
    exo = Cia402Exoskeleton(
        b,
        exoskeleton_spec(cfg),
        defects=[defect] if defect else [],
        environ={"EXOHIL_ALLOW_DEFECTS": "1"},
    )
    try:
        h = Harness(
            a,
            Codec.load(cfg.bus.dbc),
            cfg.robot.node_ids,
            period_s=cfg.timing.period_s,
            pace=False,
            service=exo.poll,
            profile=drive_profile(cfg),
        )
        return run_suite(h, cfg, channel="cia402-mutation", interface="loopback")
    finally:
        exo.close()
        a.shutdown()
        b.shutdown()


def failed(suite: SuiteResult) -> set[str]:
    return {r.id for r in suite.results if r.status in (Status.FAIL, Status.ERROR)}


def test_every_defect_has_an_expectation() -> None:
    assert set(EXPECTED) == set(DEFECT_NAMES)


@pytest.mark.parametrize("defect", [None, *DEFECT_NAMES])
def test_suite_fails_with_the_matching_checks(defect: str | None) -> None:
    suite = run_inprocess(defect)
    got = failed(suite)
    by_id = {r.id: r for r in suite.results}
    for check_id in {*E2E_CHECKS, *AUTH_CHECK_IDS}:  # not applicable: never passed
        assert by_id[check_id].status is Status.SKIP
        assert "not applicable" in by_id[check_id].detail
    if defect is None:
        assert not got, [r.summary() for r in suite.results if r.id in got]
        passed = {r.id for r in suite.results if r.status is Status.PASS}
        assert passed == {r.id for r in suite.results} - set(E2E_CHECKS) - set(AUTH_CHECK_IDS)
        return
    want = EXPECTED[defect]
    assert want <= got, f"{defect}: expected {sorted(want)} to fail, failed {sorted(got)}"
    assert got - want <= ALSO, f"{defect}: unrelated failures {sorted(got - want - ALSO)}"
    assert "DRV-DEF-01" in got


@pytest.mark.slow
@pytest.mark.parametrize("defect", [None, "slew_clamp_off"])
def test_cli_against_the_firmware_process(  # type: ignore[no-untyped-def]
    firmware, vbus_dir: Path, monkeypatch: pytest.MonkeyPatch, defect: str | None
) -> None:
    monkeypatch.setenv("EXOHIL_ALLOW_DEFECTS", "1")
    monkeypatch.setenv("EXOHIL_DRIVES__RANGE_CHECK", '"on"')
    args = ["--bus", "cia402-conf", "--config", "cia402", "--profile", "cia402"]
    firmware(*args, *(["--defect", defect] if defect else []))
    out = vbus_dir / "suite.json"
    run = CliRunner().invoke(
        cli, ["conformance", *args, "--interface", "exovcan", "--json", str(out)]
    )
    results = {r["id"]: r["status"] for r in json.loads(out.read_text())["checks"]}
    assert {results[c] for c in {*E2E_CHECKS, *AUTH_CHECK_IDS}} == {"skip"}
    if defect is None:
        assert run.exit_code == 0, run.output
        assert "fail" not in results.values() and "error" not in results.values()
    else:
        assert run.exit_code == 1, run.output
        assert results["TRQ-SLEW-01"] == "fail" and results["DRV-DEF-01"] == "fail"
