"""PNG figures of a session, in the style of the paper's Figures 2–6.

- ``velocity.png``: desired vs measured joint velocity, one panel per joint (Fig. 2/4);
- ``velocity_error.png``: velocity tracking error per joint (Fig. 3/5);
- ``torque.png``: commanded torque with the amplitude limits;
- ``torque_increment.png``: torque increment per sample with the rate limits (Fig. 6);
- ``psi.png``: evolution of the diagonal of the estimated PPJM ψ̂ (when logged).

Several analyses can be overlaid (one colour each) for comparisons.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from exo_hil.report.analysis import Analysis, FloatArray

_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")


def _figure(n: int, title: str):  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(n, 1, figsize=(9, 1.9 * n + 1.0), sharex=True, squeeze=False)
    fig.suptitle(title)
    return fig, [row[0] for row in axes]


def fixed_layout(fig, *, top_in: float = 0.55, bottom_in: float = 0.5) -> None:  # type: ignore[no-untyped-def]
    """Margins in inches, the same for every figure of a kind: room for the two-line
    joint labels on the left, the title on top and the time axis below.
    ``tight_layout`` would measure every text first, which costs a third of a figure."""
    width, height = fig.get_size_inches()
    fig.subplots_adjust(
        left=0.95 / width,
        right=1 - 0.2 / width,
        top=1 - top_in / height,
        bottom=bottom_in / height,
        hspace=0.18,
    )


def _finish(fig, path: Path) -> Path:  # type: ignore[no-untyped-def]
    import matplotlib.pyplot as plt

    fixed_layout(fig)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def envelope(t: FloatArray, y: FloatArray, points: int = 2000) -> tuple[FloatArray, FloatArray]:
    """``(t, y)`` thinned for drawing: each bucket of samples keeps its min and its max.

    A 20 s run has 20 000 samples per line, more than twenty per pixel column of a
    figure (the axes are ~850 px wide at 110 dpi); the min and max of 1000 buckets (in
    time order) give the same picture -- every peak, and so every limit violation,
    stays visible -- at a fraction of the cost.
    """
    n = len(y)
    if n <= points:
        return t, y
    size = -(-2 * n // points)  # samples per bucket, two kept per bucket
    m = n // size * size
    blocks = y[:m].reshape(-1, size)
    base = np.arange(0, m, size)
    lo = base + np.argmin(blocks, axis=1)
    hi = base + np.argmax(blocks, axis=1)
    idx = np.unique(np.concatenate([lo, hi, np.arange(m, n)]))  # sorted, no repeats
    return t[idx], y[idx]


def plot_all(analyses: Sequence[Analysis], out_dir: Path, prefix: str = "") -> list[Path]:
    """Write every figure for ``analyses`` (overlaid) into ``out_dir``; return the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with_series = [a for a in analyses if a.series is not None and len(a.series.t_s)]
    if not with_series:
        return []
    n = len(with_series[0].joints)
    paths = []
    joints = with_series[0].joints
    # desired vs measured velocity
    fig, axes = _figure(n, "Joint velocity: desired vs measured")
    first = with_series[0].series
    assert first is not None
    for i, ax in enumerate(axes):
        ax.plot(*envelope(first.t_s, first.dq_ref[:, i]), "k--", lw=1.2, label="desired")
        for k, a in enumerate(with_series):
            s = a.series
            assert s is not None
            ax.plot(*envelope(s.t_s, s.dq[:, i]), color=_COLOURS[k % 6], lw=0.9, label=a.controller)
        ax.set_ylabel(f"{joints[i]}\nrad/s", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=len(with_series) + 1)
    axes[-1].set_xlabel("time (s)")
    paths.append(_finish(fig, out_dir / f"{prefix}velocity.png"))
    # velocity error
    fig, axes = _figure(n, "Velocity tracking error y_d − y")
    for i, ax in enumerate(axes):
        for k, a in enumerate(with_series):
            s = a.series
            assert s is not None
            rms = a.rms_velocity_error[i]
            ax.plot(
                *envelope(s.t_s, s.dq_ref[:, i] - s.dq[:, i]),
                color=_COLOURS[k % 6],
                lw=0.8,
                label=f"{a.controller} (RMS {rms:.4f})",
            )
        ax.set_ylabel(f"{joints[i]}\nrad/s", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time (s)")
    paths.append(_finish(fig, out_dir / f"{prefix}velocity_error.png"))
    # torque and torque increment with their limits
    for name, title, key in (
        ("torque.png", "Commanded torque u with the amplitude limits", "u"),
        ("torque_increment.png", "Torque increment Δu per sample with the rate limits", "du"),
    ):
        fig, axes = _figure(n, title)
        for i, ax in enumerate(axes):
            audit = with_series[0].audit[i]
            limit = audit.u_limit if key == "u" else audit.du_limit
            for k, a in enumerate(with_series):
                s = a.series
                assert s is not None
                values = s.u_cmd[:, i]
                t = s.t_s
                if key == "du":
                    values = np.diff(values)
                    t = t[1:]
                ax.plot(*envelope(t, values), color=_COLOURS[k % 6], lw=0.8, label=a.controller)
            for sign in (1, -1):
                ax.axhline(sign * limit, color="k", ls=":", lw=1.0)
            ax.set_ylabel(f"{joints[i]}\n{'N·m' if key == 'u' else 'N·m/sample'}", fontsize=8)
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8, ncol=len(with_series))
        axes[-1].set_xlabel("time (s)")
        paths.append(_finish(fig, out_dir / f"{prefix}{name}"))
    # PPJM estimates
    psi_keys = sorted({key for a in with_series for key in (a.series.psi_diag if a.series else {})})
    if psi_keys:
        fig, axes = _figure(len(psi_keys), "Diagonal of the estimated PPJM")
        for ax, key in zip(axes, psi_keys, strict=True):
            for a in with_series:
                s = a.series
                if s is None or key not in s.psi_diag:
                    continue
                for i in range(s.psi_diag[key].shape[1]):
                    label = f"{a.controller} {i + 1}"
                    ax.plot(*envelope(s.t_s, s.psi_diag[key][:, i]), lw=0.8, label=label)
            ax.set_ylabel(key, fontsize=8)
            ax.set_yscale("symlog", linthresh=1e-4)
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=7, ncol=5)
        axes[-1].set_xlabel("time (s)")
        paths.append(_finish(fig, out_dir / f"{prefix}psi.png"))
    return paths
