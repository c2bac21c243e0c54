"""Every sweep spec shipped in ``configs/sweeps``, as a user runs it with ``exo-hil
sweep configs/sweeps/<name>.toml``: it parses, and every one of its sessions is a
config the loader accepts (a misspelt key or a value out of range in a case fails
here, not half-way through a sweep of hundreds of sessions)."""

from __future__ import annotations

from pathlib import Path

import pytest

from exo_hil.config import load_config
from exo_hil.sweep.spec import load_spec

SPECS = sorted((Path(__file__).resolve().parents[2] / "configs" / "sweeps").glob("*.toml"))


def test_the_shipped_specs_are_found() -> None:
    assert len(SPECS) >= 20  # the folder moved or the glob is wrong otherwise


@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_every_point_of_a_shipped_spec_is_a_valid_config(path: Path) -> None:
    spec = load_spec(path)
    points = spec.points()
    assert points, f"{path.name}: no session"
    seen: set[str] = set()
    for p in points:
        cfg = load_config(spec.config, overrides=dict(p.overrides), environ={})
        assert cfg.timing.duration_s > 0.0
        assert p.key not in seen, f"{path.name}: two points with the same key {p.key}"
        seen.add(p.key)
