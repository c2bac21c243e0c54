"""FFDL-MFACC's options beyond the paper and its QP backend choice (``mfacc_options``)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_hil.control.mfacc_options import ChatterOptions, check_input_delay, pick_solver
from exo_hil.control.qp import make_qp_solver
from exo_hil.errors import ControlError

_PICK = {"coupled_problem": False, "iter_max": 20, "eps0": 0.01, "polish": False}


@pytest.mark.parametrize(
    ("qp", "coupled", "coupled_problem", "backend"),
    [
        ("auto", "piqp", False, None),  # the paper's box problem: the exact clip
        ("clip", "piqp", False, None),
        ("auto", "piqp", True, "piqp"),
        ("auto", "hildreth", True, "hildreth"),
        ("hildreth", "piqp", False, "hildreth"),
        ("piqp", "hildreth", True, "piqp"),
    ],
)
def test_the_backend_for_each_choice(
    qp: str, coupled: str, coupled_problem: bool, backend: str | None
) -> None:
    got = pick_solver(qp, coupled, **{**_PICK, "coupled_problem": coupled_problem})  # type: ignore[arg-type]
    assert (None if got is None else got.name) == backend


def test_a_solver_instance_is_used_as_is() -> None:
    solver = make_qp_solver("hildreth", iter_max=5, eps0=0.1)
    assert pick_solver(solver, "piqp", **_PICK) is solver  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("qp", "coupled", "coupled_problem", "match"),
    [
        ("clip", "piqp", True, "qp='clip' solves only the paper's box problem"),
        ("osqp", "piqp", False, r"expected qp in \('hildreth', 'piqp', 'clip', 'auto'\)"),
        ("auto", "osqp", False, "expected coupled_qp 'piqp' or 'hildreth'"),
        (3, "piqp", False, "expected qp as a backend name or a QPSolver"),
    ],
)
def test_a_bad_choice_is_named(qp: object, coupled: str, coupled_problem: bool, match: str) -> None:
    with pytest.raises(ControlError, match=match):
        pick_solver(qp, coupled, **{**_PICK, "coupled_problem": coupled_problem})  # type: ignore[arg-type]


@given(st.one_of(st.integers(-5, 15), st.booleans(), st.floats(0, 3), st.none()))
def test_the_input_delay_is_an_int_from_0_to_10(value: object) -> None:
    if isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= 10:
        assert check_input_delay(value) == value
        assert check_input_delay(np.int64(value)) == value
    else:
        with pytest.raises(ControlError, match="input_delay"):
            check_input_delay(value)


def test_chatter_options_are_broadcast_per_joint_and_checked() -> None:
    ok = ChatterOptions.check(
        3,
        du_deadband=0.01,
        velocity_filter=[1.0, 0.5, 0.25],
        velocity_filter_order=2,
        velocity_filter_scope="increments",
        du_deadband_carry=np.bool_(True),
    )
    assert ok.du_deadband.tolist() == [0.01] * 3 and ok.velocity_filter.tolist() == [1, 0.5, 0.25]
    assert (ok.velocity_filter_order, ok.velocity_filter_scope, ok.du_deadband_carry) == (
        2,
        "increments",
        True,
    )
    with pytest.raises(ControlError, match=r"velocity_filter \(α\) in \(0, 1\]"):
        ChatterOptions.check(
            3,
            du_deadband=0.0,
            velocity_filter=0.0,
            velocity_filter_order=1,
            velocity_filter_scope="all",
            du_deadband_carry=False,
        )
