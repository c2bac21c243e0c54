"""The default session (paper Example 3, realistic drives) completes and tracks.

Regression test for the instability after ~2.5 s: with the drives applying commands
at the next SYNC and a 17-bit encoder, the paper's estimator fitted quantization noise
and misaligned increments, ψ̂1 collapsed and a drive faulted on over-speed. The
default configuration now compensates the one-sample delay and puts a dead zone on
the estimator (``controller.mfacc.delay_compensation``, ``dead_zone_rad_s``).
"""

from __future__ import annotations

import numpy as np

from exo_hil.config.loader import load_config
from exo_hil.runtime.controllers import mfacc_input_delay
from exo_hil.runtime.runner import RunOptions, run_session


def test_default_session_is_stable_and_tracks() -> None:
    # 5 s: the unfixed loop faults at ~2.5-3 s (about 12 s of wall time)
    cfg = load_config(None, overrides={"timing.duration_s": 5.0}, environ={})
    assert cfg.drives.apply_at == "sync" and mfacc_input_delay(cfg) == 1
    result = run_session(cfg, RunOptions(log_path=None, sim="inprocess"))
    assert result.exit_code == 0, result.reason
    assert result.run_cycles == 5000
    assert result.limit_violations == 0
    rms = np.array(result.rms_velocity_error)
    assert np.all(rms < 0.08), rms  # measured 0.03..0.056 (20 s: 0.03..0.054)


def test_delay_compensation_follows_the_drives() -> None:
    env: dict[str, str] = {}
    receipt = load_config(None, overrides={"drives.apply_at": "receipt"}, environ=env)
    assert mfacc_input_delay(receipt) == 0
    off = load_config(None, overrides={"controller.mfacc.delay_compensation": "off"}, environ=env)
    assert mfacc_input_delay(off) == 0
    on = load_config(
        None,
        overrides={"controller.mfacc.delay_compensation": "on", "drives.apply_at": "receipt"},
        environ=env,
    )
    assert mfacc_input_delay(on) == 1
