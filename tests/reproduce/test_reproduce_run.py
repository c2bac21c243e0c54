"""A short reproduction writes its reports and figures, with zero limit violations."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from click.testing import CliRunner

from exo_hil.cli.reproduce import command
from exo_hil.report.analysis import analyze, read_for_analysis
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


def _without_costs(value: object) -> object:
    """A report with what depends on the machine or the folder taken out."""
    if isinstance(value, dict):
        return {
            k: _without_costs(v)
            for k, v in value.items()
            if k not in {"log", "us_per_cycle"} and not k.endswith("wall_s")
        }
    if isinstance(value, list):
        return [_without_costs(v) for v in value]
    return value


def test_the_compiled_drive_bank_reproduces_the_scalar_drives_bit_for_bit(
    tmp_path: Path,
) -> None:
    """Stepped as the compiled bank, the reproduction's drives give the scalar drives'
    report and, bit for bit, the same logged joint series, with the realistic drives
    (rate limits, latency, torque quantisation and friction all act) and the ideal
    ones. (The log holds what the frames carry: a bank whose torques are 1 % off
    fails this; one off below the encoder's and the frames' resolution cannot.)"""
    reports = [
        reproduce(
            [1],
            tmp_path / name,
            jobs=1,
            variants=("realistic", "ideal"),
            duration_s=0.3,
            plots=False,
            bank=bank,
        )
        for name, bank in (("bank", True), ("scalar", False))
    ]
    runs = [_without_costs(r["runs"]) for r in reports]
    assert runs[0] == runs[1]
    assert len(reports[0]["runs"]) == 6
    for with_bank, scalar in zip(reports[0]["runs"], reports[1]["runs"], strict=True):
        a, b = (analyze(read_for_analysis(r["log"])).series for r in (with_bank, scalar))
        assert a is not None and b is not None and len(a.t_s) == 300
        for name in ("q", "dq", "tau_applied", "u_cmd"):
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name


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
    assert report["duration_s"] == [0.2]
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "Shortened runs" in md and "at or below the paper" not in md
    # --reuse takes up every finished run and says so; an interrupted one runs again
    stored = out / "logs" / "ex1-mfac-ideal.result.json"
    data = json.loads(stored.read_text(encoding="utf-8"))
    data["result"]["exit_code"] = 130
    stored.write_text(json.dumps(data), encoding="utf-8")
    again = CliRunner().invoke(
        command,
        [
            *("--example", "1", "--variant", "ideal", "--no-plots", "--reuse"),
            *("--duration", "0.2", "--jobs", "1", "--out", str(out)),
        ],
    )
    assert again.exit_code == 0, again.output
    lines = {line.split()[0]: line for line in again.output.splitlines() if " s  " in line}
    assert "(log reused)" in lines["ex1-mfacc-ideal"]
    assert "(ran again: its session was interrupted)" in lines["ex1-mfac-ideal"]
    longer = CliRunner().invoke(
        command,
        [
            *("--example", "1", "--variant", "ideal", "--no-plots", "--reuse"),
            *("--duration", "0.3", "--jobs", "1", "--out", str(out)),
        ],
    )
    assert longer.exit_code == 0, longer.output
    assert longer.output.count("(ran again: its log is of other settings") == 3


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def test_sigterm_stops_the_reproduction_and_its_workers(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "exo_hil", "reproduce", "--example", "1", "--no-plots"]
    cmd += ["--variant", "ideal", "--duration", "3", "--jobs", "2", "--out", str(tmp_path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    workers: list[int] = []
    while time.monotonic() < deadline and len(workers) < 2:
        time.sleep(0.2)
        workers = [c for c in _children(proc.pid) if "spawn_main" in _cmdline(c)]
    assert len(workers) == 2, "the worker processes did not start"
    time.sleep(1.0)  # both are inside a session now
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "interrupted: the reproduction stopped" in err
    time.sleep(0.5)
    assert [w for w in workers if Path(f"/proc/{w}").exists()] == []
    assert not (tmp_path / "report.json").exists()


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""
