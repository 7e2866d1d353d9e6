"""Numbers as printed in the paper, in one place, for the audit and the reproduction report.

Nothing here feeds a design: these are what our computed numbers are compared to.
"""

from __future__ import annotations

import numpy as np

from twsbr.plant.model import A1_PRINTED, A2_PRINTED, B1_PRINTED, B2_PRINTED

EQ38_A1 = A1_PRINTED
EQ38_B1 = B1_PRINTED
EQ39_A2 = A2_PRINTED
EQ39_B2 = B2_PRINTED
EQ38_DECIMALS = 3  # Eq. 38/39 are printed with three decimals

# Table 2: K of each controller (one row, sign convention not stated).
TABLE2_K = {
    "pp": np.array([0.8391, 8.2436, 0.4079, 0.2342]),
    "lqr": np.array([100.0000, 20.8668, 105.6967, 5.9927]),
    "lmi_smc": np.array([12.6884, 17.2798, 22.4561, 20.9620]),
    "lmi_hinf": np.array([1.7546, 95.8777, 1.7977, 10.6114]),
}
TABLE2_DECIMALS = 4

# Section 4.1: the P and K of the LMI-SMC balance law.
SEC41_P = np.array(
    [
        [2.2161, 0.9628, 2.6787, 1.7761],
        [0.9628, 2.2159, 1.7316, 1.5750],
        [2.6787, 1.7316, 5.6874, 3.1574],
        [1.7761, 1.5750, 3.1574, 2.9177],
    ]
)
SEC41_K = TABLE2_K["lmi_smc"]
SEC41_X0 = (0.0, 0.1, 0.3, 0.3)  # theta(0), psi(0), dtheta(0), dpsi(0) of section 4.1
SEC41_DELTA_F = 0.90
SEC41_EPS0 = 0.10
SEC41_BOUNDARY = 0.05

# Section 4.2: the steering design.
SEC42_P = np.diag([1e5, 1e5])
SEC42_F = np.array([[0.0041, 32.9711], [-0.0041, -32.9711]])  # u = [v_l, v_r] = F x
SEC42_ETA = np.array([50.0, 50.0])

# Section 4.1.1: peak voltages of the baselines in Fig. 4(e), V.
FIG4_PEAKS = {"lmi_hinf": 31.0, "lqr": -43.0}
VOLTAGE_LIMIT = 24.0

# Table 3: IATE, IAPE, IASA, CWPEI (%) per experiment and controller.
TABLE3 = {
    ("1", "pp"): (0.267, 0.733, 0.62, 19.21),
    ("1", "lqr"): (0.104, 0.488, 0.089, 18.19),
    ("1", "lmi_smc"): (0.301, 0.5, 0.105, 18.82),
    ("1", "lmi_hinf"): (5.809, 4.373, 2.385, 23.61),
    ("2", "pp"): (3.204, 15.953, 0.62, 43.32),
    ("2", "lqr"): (0.102, 0.483, 0.089, 18.13),
    ("2", "lmi_smc"): (0.343, 0.79, 0.105, 19.97),
    ("2", "lmi_hinf"): (7.648, 15.656, 2.385, 54.80),
    ("3H", "pp"): (0.379, 1.024, 0.62, 21.83),
    ("3M", "pp"): (0.274, 0.726, 0.62, 19.43),
    ("3H", "lqr"): (0.213, 1.016, 0.089, 24.03),
    ("3M", "lqr"): (0.102, 0.479, 0.089, 19.12),
    ("3H", "lmi_smc"): (0.375, 0.679, 0.105, 19.88),
    ("3M", "lmi_smc"): (0.397, 0.566, 0.105, 19.41),
    ("3H", "lmi_hinf"): (8.417, 4.834, 2.385, 32.91),
    ("3M", "lmi_hinf"): (5.926, 4.402, 2.385, 26.51),
}
TABLE3_DECIMALS = 3  # IATE, IAPE, IASA (trailing zeros dropped: "0.5", "0.62")
TABLE3_CWPEI_DECIMALS = 2
CWPEI_WEIGHTS = (0.3, 0.5, 0.2)  # section 4.3: w1, w2, w3 of Eq. 70
# Eq. 71 as printed in section 4.3 (fractions).
PER = {"lmi_smc": 0.0576, "pp": 0.5566, "lqr": 0.2430, "lmi_hinf": 0.5692}

# Section 5 (Fig. 17): the Simscape floor's friction coefficients, the run's
# duration and the distance it travelled (5 m commanded, "about 4.8 m" reached).
SEC5_MU_KINETIC = 0.3
SEC5_MU_STATIC = 0.5
SEC5_DURATION = 10.0
SEC5_DISTANCE = (5.0, 4.8)
SEC5_ROLL = 0.03  # rad, "the roll angle fluctuates within ... about 0.03"

# Experiment 3 as printed: payload M 0.2 -> 0.3 kg (wheel mass "remains at 0.065 kg"),
# height H 0.14 -> 0.20 m.  Table 1 has M = 0.703 kg, m = 0.051 kg, H = 0.112 m.
EXP3 = {"M": (0.2, 0.3), "m": 0.065, "H": (0.14, 0.20)}
