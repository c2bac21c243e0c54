"""The virtual exoskeleton's narrow config (``firmware_sim.spec``) and its one builder."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_hil.can.codec import Codec
from exo_hil.config import load_config
from exo_hil.errors import FirmwareError
from exo_hil.runtime.exoskeleton_spec import exoskeleton_spec
from firmware_sim.exoskeleton import VirtualExoskeleton
from firmware_sim.params import DriveParams, PatientParams, PlantParams
from firmware_sim.spec import ExoskeletonSpec


def _spec(**fields: object) -> ExoskeletonSpec:
    base: dict[str, object] = {
        "node_ids": (1, 2, 3),
        "period_s": 0.001,
        "drives": DriveParams(),
        "plant": PlantParams(),
        "patient": PatientParams(),
    }
    return ExoskeletonSpec(**{**base, **fields})  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["example3", "moteus", "cia402"])
def test_the_builder_takes_exactly_what_the_firmware_reads(name: str) -> None:
    cfg = load_config(name, environ={})
    spec = exoskeleton_spec(cfg)
    assert spec.node_ids == cfg.robot.node_ids and spec.n == cfg.robot.n
    assert spec.period_s == cfg.timing.period_s
    assert (spec.drives, spec.plant, spec.patient) == (cfg.drives, cfg.plant, cfg.patient)
    assert spec.dbc == cfg.bus.dbc
    # the spec is frozen: the firmware cannot change the session's settings
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.period_s = 0.002  # type: ignore[misc]


def test_the_exoskeleton_keeps_the_spec_it_was_given() -> None:
    cfg = load_config("example3", environ={})
    spec = exoskeleton_spec(cfg)
    exo = VirtualExoskeleton(None, Codec.load(spec.dbc), spec)
    try:
        assert exo.spec is spec
        assert [d.node for d in exo.drives] == list(cfg.robot.node_ids)
        assert exo.period_s == cfg.timing.period_s and exo.n == cfg.robot.n
    finally:
        exo.close()


@given(st.lists(st.integers(min_value=1, max_value=127), max_size=10))
def test_node_ids_are_one_or_more_distinct_ints(ids: list[int]) -> None:
    if ids and len(set(ids)) == len(ids):
        assert _spec(node_ids=tuple(ids)).n == len(ids)
    else:
        with pytest.raises(FirmwareError, match="node_ids: expected"):
            _spec(node_ids=tuple(ids))


@pytest.mark.parametrize("bad", [(1, True), (1, 2.0), ("1",)])
def test_a_node_id_that_is_not_an_int_is_refused(bad: tuple[object, ...]) -> None:
    with pytest.raises(FirmwareError, match="node_ids: expected one or more int node ids"):
        _spec(node_ids=bad)


@pytest.mark.parametrize("period", [0.0, -0.001, math.inf, math.nan])
def test_the_period_must_be_finite_and_positive(period: float) -> None:
    with pytest.raises(FirmwareError, match=r"period_s: expected a finite period > 0 s"):
        _spec(period_s=period)
