"""What a session refuses before it enables a drive: a DBC that cannot carry its limits."""

from __future__ import annotations

from pathlib import Path

import pytest

from exo_hil.can.codec import Codec
from exo_hil.config import load_config
from exo_hil.errors import ConfigRangeError, DbcError
from exo_hil.profiles.exo import check_limits_fit
from exo_hil.runtime.runner import RunOptions, run_session


def test_limits_beyond_the_command_signal_are_refused() -> None:
    codec = Codec.load("exo.dbc")
    check_limits_fit(load_config(None, environ={}), codec)  # ±10 N·m in ±30: fine
    cfg = load_config(None, overrides={"limits.torque_max_nm": 40.0}, environ={})
    with pytest.raises(ConfigRangeError, match=r"joint 1 .*\[-10, 40\].*Node1_Torque.*\[-30, 30\]"):
        check_limits_fit(cfg, codec)
    cfg = load_config(None, overrides={"limits.torque_min_nm": -31.0}, environ={})
    with pytest.raises(ConfigRangeError, match="carries only"):
        run_session(cfg, RunOptions(log_path=None, sim="inprocess"))


def test_a_dbc_with_a_lint_error_is_refused_before_the_session(tmp_path: Path) -> None:
    text = Codec.load("exo.dbc").dbc_text.replace(
        "Node1_Torque : 24|16@1- (0.001,0) [-30|30]", "Node1_Torque : 24|8@1- (0.001,0) [-30|30]"
    )
    narrow = tmp_path / "narrow.dbc"
    narrow.write_text(text, encoding="utf-8")
    cfg = load_config(None, overrides={"bus.dbc": str(narrow)}, environ={})
    log = tmp_path / "never.mcap"
    with pytest.raises(DbcError, match="E008") as err:
        run_session(cfg, RunOptions(log_path=log, sim="inprocess"))
    assert err.value.exit_code == 2
    assert not log.exists()
