"""The run matrix and the analytic payload bound."""

from __future__ import annotations

import numpy as np
import pytest

from exo_hil.config import load_config
from exo_hil.errors import ConfigError
from exo_hil.reproduce.metrics import payload_bound
from exo_hil.reproduce.plan import ABLATIONS, IDEAL_DRIVES, PAPER_LAW, VARIANTS, plan_runs


def test_plan_covers_every_example_controller_and_variant() -> None:
    specs = plan_runs([1, 2, 3])
    keys = [s.key for s in specs]
    assert len(keys) == len(set(keys))
    # 8 realistic + 8 ideal + 3 each of robust, envelope, envelope-ideal, piqp + ablation
    assert len(specs) == 28 + len(ABLATIONS)
    assert specs[0].example == 3  # the longest runs first
    assert {"ex1-observer-mfac-realistic", "ex2-asmc-ideal", "ex3-mfacc-piqp"} <= set(keys)
    for s in specs:
        assert dict(s.overrides)["controller.name"] == s.controller
        if s.variant == "ideal":
            assert IDEAL_DRIVES.items() <= dict(s.overrides).items()
        if s.variant != "robust":  # the paper's law everywhere else
            assert PAPER_LAW.items() <= dict(s.overrides).items()


def test_plan_duration_and_unknown_names() -> None:
    specs = plan_runs([2], ["realistic"], duration_s=1.5)
    assert all(dict(s.overrides)["timing.duration_s"] == 1.5 for s in specs)
    assert set(VARIANTS) >= {"realistic", "ideal", "envelope", "piqp"}
    with pytest.raises(ConfigError):
        plan_runs([4])
    with pytest.raises(ConfigError):
        plan_runs([1], ["perfect"])


def test_paper_law_switches_the_extra_options_off() -> None:
    cfg = load_config("example3", overrides=dict(PAPER_LAW), environ={})
    assert cfg.controller.mfacc.delay_compensation == "off"
    assert cfg.controller.mfacc.dead_zone_rad_s == (0.0,) * 5


def test_ideal_variant_is_a_valid_config() -> None:
    cfg = load_config("example2", overrides=dict(IDEAL_DRIVES), environ={})
    d = cfg.drives
    assert d.apply_at == "receipt"
    assert d.torque_resolution_nm == 0.0
    assert d.velocity_filter_hz == 0.0


def test_payload_bound_matches_a_numerical_integration() -> None:
    cfg = load_config("example2", environ={})
    b = payload_bound(cfg)
    d, r = cfg.patient.payload_nm, cfg.limits.rate_max_nm_s[0]
    t = np.linspace(0.0, d / r, 200001)
    for inertia, rms in zip(b.inertia_kg_m2, b.rms_lower_bound_rad_s, strict=True):
        e = (d * t - r * t**2 / 2) / inertia
        integral = float(np.sum((e[1:] ** 2 + e[:-1] ** 2) / 2 * np.diff(t)))
        assert rms == pytest.approx((integral / cfg.timing.duration_s) ** 0.5, rel=1e-6)
    assert all(p > 0 for p in b.peak_error_rad_s)
