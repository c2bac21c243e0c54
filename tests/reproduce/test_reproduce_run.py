"""A short reproduction writes its reports and figures, with zero limit violations."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from exo_hil.cli.reproduce import command
from exo_hil.reproduce.pipeline import reproduce


def _check_report(out: Path, runs: int) -> dict[str, object]:
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert len(report["runs"]) == runs
    assert report["checks"]["zero_violations"] is True
    assert report["checks"]["violations_total"] == 0
    for r in report["runs"]:
        assert r["violations"] == 0
        assert Path(r["log"]).is_file()
        for audit in r["audit"]:
            assert audit["violations_u"] == audit["violations_du"] == 0
            assert audit["max_abs_u"] <= audit["u_limit"] + 1e-9
            assert audit["max_abs_du"] <= audit["du_limit"] + 1e-9
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "Table 2" in md and "Limits audit" in md
    for fig in report["figures"]:
        assert (out / fig).is_file() and (out / fig).stat().st_size > 10_000
    return report


def test_short_reproduction_of_example2(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    report = reproduce(
        [2], out, jobs=2, variants=("ideal", "envelope-ideal", "piqp"), duration_s=0.2
    )
    _check_report(out, runs=5)
    table = report["table2"][0]["controllers"]
    assert set(table) == {"mfacc", "asmc", "mfac"}
    assert table["mfacc"]["paper"] == [0.0156, 0.0278, 0.0187]
    qp = report["hildreth_vs_piqp"][0]
    assert qp["samples_compared"] == 200
    assert report["envelope"][0]["violations_on"] == 0
    assert "payload_bound" in report
    figures = {Path(f).name for f in report["figures"]}
    assert {"ex2-mfacc-ideal.png", "ex2-asmc-ideal.png", "ideal_rms.png"} <= figures


def test_cli_writes_report_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "cli"
    result = CliRunner().invoke(
        command,
        [
            *("--example", "1", "--variant", "ideal"),
            *("--duration", "0.2", "--jobs", "1", "--out", str(out)),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "limit violations: 0" in result.output
    report = _check_report(out, runs=3)
    assert {r["controller"] for r in report["runs"]} == {"mfacc", "observer-mfac", "mfac"}
