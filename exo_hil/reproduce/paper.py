"""What the paper states (Pei et al., Actuators 2024, 13, 382; spec §6, §8), as data.

Only the paper's own numbers live here: the parameters of Table 1, the limits, the
trajectories and the RMS of Table 2. Nothing here is a result of ours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Table 1 (common to FFDL-MFACC and the observer-based MFAC)
RHO = 1.0
THETA = 1.0
ZETA = 0.1
LAM = 0.6
B = 1e-5
PSI_0 = 1.0  #: ψ̂1(1) = ψ̂2(1) = I
GAMMA_3DOF = (255.0, 105.0, 51.0)
GAMMA_5DOF = (255.0, 105.0, 51.0, 3.0, 6.0)
HILDRETH_ITER_MAX = 20
HILDRETH_EPS0 = 0.01

#: actuator capability (§4.1): |u| <= 10 N·m, |Δu| <= 0.02 N·m per sample of T = 1 ms
U_MAX_NM = 10.0
DU_MAX_NM = 0.02
PERIOD_S = 0.001
DURATION_S = 20.0

#: desired velocities y_d,i(t) = c_i (1 − cos(2π t / P_i))
AMPLITUDE_RAD_S = (math.pi / 24, math.pi / 8, math.pi / 12, math.pi / 12, math.pi / 4)
PERIOD_TRAJ_S = (6.0, 5.0, 4.0, 3.0, 2.0)

#: observer-based MFAC (§4.1): K = 0.9 I, η = 0.02; ASMC (§4.2): K_D = 5 I, Λ = 2 I, Γ = 20 I
OBSERVER_GAIN = 0.9
OBSERVER_ETA = 0.02
ASMC_KD = 5.0
ASMC_LAM = 2.0
ASMC_GAMMA_A = 20.0

#: Example 2's payload: 5 N·m from t = 10 s (the joint is not stated)
PAYLOAD_NM = 5.0
PAYLOAD_START_S = 10.0

#: Table 2: RMS of the velocity error over the 20 000 samples of Example 2, rad/s
TABLE2: dict[str, tuple[float, ...]] = {
    "asmc": (0.0470, 0.0690, 0.0690),
    "mfacc": (0.0156, 0.0278, 0.0187),
}


@dataclass(frozen=True)
class Example:
    """One of the paper's examples: its config and the controllers it compares."""

    number: int
    config: str
    title: str
    controllers: tuple[str, ...]  #: the paper's controller first, then the baselines
    figures: dict[str, str]  #: controller -> the paper's figure it corresponds to


EXAMPLES: dict[int, Example] = {
    1: Example(
        1,
        "example1",
        "3-DOF, actuators saturated",
        ("mfacc", "observer-mfac", "mfac"),
        {"observer-mfac": "Fig. 2", "mfacc": "Fig. 3"},
    ),
    2: Example(
        2,
        "example2",
        "3-DOF, 5 N·m payload from t = 10 s",
        ("mfacc", "asmc", "mfac"),
        {"asmc": "Fig. 4", "mfacc": "Fig. 5"},
    ),
    3: Example(3, "example3", "5-DOF", ("mfacc", "mfac"), {"mfacc": "Fig. 6"}),
}
