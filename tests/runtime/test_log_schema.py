"""Every record of a real session log conforms to its channel's JSON Schema."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from exo_hil.config import load_config
from exo_hil.report.analysis import analyze
from exo_hil.report.logfile import read_log
from exo_hil.runtime.runner import RunOptions, run_session

_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,),
    "array": (list,),
    "string": (str,),
    "integer": (int,),
    "number": (int, float),
    "boolean": (bool,),
}


def violations(value: Any, schema: dict[str, Any], where: str = "$") -> list[str]:
    """The places where ``value`` breaks ``schema`` (the subset of JSON Schema we use)."""
    out: list[str] = []
    kind = schema.get("type")
    if kind is not None:
        ok = isinstance(value, _TYPES[kind])
        if kind in ("integer", "number") and isinstance(value, bool):
            ok = False
        if not ok:
            return [f"{where}: expected {kind}, got {type(value).__name__} {value!r}"]
    if "enum" in schema and value not in schema["enum"]:
        out.append(f"{where}: {value!r} not in {schema['enum']}")
    if "oneOf" in schema and not any(value == s.get("const") for s in schema["oneOf"]):
        out.append(f"{where}: {value!r} matches none of oneOf")
    if isinstance(value, dict):
        for key in schema.get("required", []):
            if key not in value:
                out.append(f"{where}: missing {key!r}")
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                out += violations(value[key], sub, f"{where}.{key}")
    if isinstance(value, list) and "items" in schema:
        for i, item in enumerate(value):
            out += violations(item, schema["items"], f"{where}[{i}]")
    return out


def test_every_message_of_a_session_log_matches_its_schema(tmp_path: Path) -> None:
    cfg = load_config("example1", overrides={"timing.duration_s": 0.3}, environ={})
    path = tmp_path / "s.mcap"
    res = run_session(cfg, RunOptions(log_path=path, sim="inprocess"))
    assert res.reason == "completed"
    seen: dict[str, int] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {
            cid: json.loads(summary.schemas[c.schema_id].data)
            for cid, c in summary.channels.items()
        }
        for _, channel, message in reader.iter_messages():
            record = json.loads(message.data)  # strict JSON: NaN would parse, 'nan' would not
            bad = violations(record, schemas[channel.id])
            assert not bad, f"{channel.topic}: {bad[:3]}"
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert set(seen) == {
        "/can",
        "/joint_states",
        "/joint_targets",
        "/controller",
        "/drives",
        "/events",
        "/timing",
    }
    # one /controller, /timing and /drives record per cycle, plus the closing /drives one
    assert seen["/controller"] == seen["/timing"] == seen["/drives"] - 1 >= 300


def test_the_checker_finds_violations() -> None:
    schema = {
        "type": "object",
        "required": ["a"],
        "properties": {
            "a": {"type": "integer"},
            "b": {"type": "array", "items": {"type": "string"}},
        },
    }
    assert violations({"a": 1, "b": ["x"]}, schema) == []
    assert violations({"b": ["x"]}, schema) == ["$: missing 'a'"]
    assert violations({"a": True}, schema) and violations({"a": 1, "b": [2]}, schema)


def test_controller_records_carry_the_psi_diagonal_or_the_full_matrix(tmp_path: Path) -> None:
    logged = {}
    for psi in ("diagonal", "full"):
        over = {"timing.duration_s": 0.05, "log.psi": psi}
        cfg = load_config("example1", overrides=over, environ={})
        path = tmp_path / f"{psi}.mcap"
        assert run_session(cfg, RunOptions(log_path=path, sim="inprocess")).reason == "completed"
        log = read_log(path)
        logged[psi] = [m["info"] for _, m in log.messages("/controller")]
        series = analyze(log).series
        assert series is not None and series.psi_diag["psi1"].shape[1] == 3
    diag, full = logged["diagonal"], logged["full"]
    assert len(diag) == len(full) >= 50
    assert all(len(d["psi1"]) == len(d["psi2"]) == 3 for d in diag)
    assert all(len(f["psi1"]) == len(f["psi2"]) == 9 for f in full)
    # the same deterministic session: the diagonal is the full matrix's (row-major)
    for d, f in zip(diag, full, strict=True):
        assert d["psi1"] == f["psi1"][::4] and d["psi2"] == f["psi2"][::4]
        assert d["theta"] == f["theta"]
