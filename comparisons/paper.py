"""The seed paper's reported numbers (mean target loss / energy), for the report's side-by-side
tables. Keys are this toolkit's method names."""

from __future__ import annotations

MAIN: dict[str, dict[str, tuple[float, float]]] = {
    "burgers": {
        "pid": (1.30e-1, 6.56), "bppo": (5.90e-4, 9.72), "bc": (4.78e-4, 10.73),
        "decision-diffuser": (2.46e-4, 5.18), "rdm": (2.70e-4, 7.01), "diffphycon": (1.62e-4, 5.15),
        "adaptdiffuser": (2.28e-4, 4.65), "sedc": (9.80e-5, 5.01),
    },
    "kuramoto": {
        "pid": (7.99e-1, 30.35), "bppo": (1.56e-4, 26.64), "bc": (1.52e-4, 27.59),
        "decision-diffuser": (3.88e-5, 27.48), "rdm": (4.60e-4, 29.03), "diffphycon": (4.80e-4, 18.72),
        "adaptdiffuser": (1.76e-5, 26.23), "sedc": (8.90e-6, 14.90),
    },
    "pendulum": {
        "pid": (8.64e-3, 2.28e-1), "bppo": (3.63e-3, 4.16e-3), "bc": (3.63e-3, 4.20e-3),
        "decision-diffuser": (6.65e-4, 9.00e-4), "rdm": (7.85e-4, 3.38e-3), "diffphycon": (6.63e-4, 1.99e-3),
        "adaptdiffuser": (8.64e-4, 5.49e-3), "sedc": (3.49e-4, 8.90e-4),
    },
}

#: Ablation target loss at 10 % / 100 % of the training data.
ABLATION: dict[str, dict[str, tuple[float, float]]] = {
    "burgers": {"sedc": (1.74e-4, 9.80e-5), "sedc-no-dsd": (1.00e-3, 8.71e-4), "sedc-no-dmd": (3.78e-4, 2.28e-4), "sedc-no-gsf": (6.67e-4, 2.62e-4)},
    "kuramoto": {"sedc": (1.12e-5, 8.90e-6), "sedc-no-dsd": (4.15e-3, 5.43e-3), "sedc-no-dmd": (5.21e-5, 1.76e-5), "sedc-no-gsf": (4.77e-5, 3.88e-5)},
    "pendulum": {"sedc": (6.21e-4, 3.49e-4), "sedc-no-dsd": (1.58e-3, 1.37e-3), "sedc-no-dmd": (1.10e-3, 6.64e-4), "sedc-no-gsf": (2.00e-3, 7.85e-4)},
}

#: Kuramoto target loss for γ = 1, 2, 4.
DMD_GAMMA: dict[str, tuple[float, float, float]] = {"sedc": (8.90e-6, 2.78e-5, 3.89e-5), "sedc-linear": (1.42e-5, 4.73e-5, 8.52e-5)}

#: Oscillator target loss: single U-Net / DMD / linear only.
DMD_ORDER: dict[str, dict[str, float]] = {
    "linear": {"sedc-no-dmd": 1.05e-6, "sedc": 8.68e-7, "sedc-linear": 1.54e-6},
    "quadratic": {"sedc-no-dmd": 6.63e-6, "sedc": 5.20e-6, "sedc-linear": 2.50e-4},
    "cubic": {"sedc-no-dmd": 7.00e-5, "sedc": 6.43e-5, "sedc-linear": 5.80e-3},
}

#: SEDC target loss under observation noise σ = 0, 1e-3, 1e-2, 1e-1.
NOISE: dict[str, tuple[float, float, float, float]] = {
    "kuramoto": (8.90e-6, 1.21e-5, 5.61e-4, 3.14e-3),
    "burgers": (9.80e-5, 1.86e-4, 2.25e-4, 6.97e-4),
}

#: MPC against SEDC: (target loss, energy, seconds). The paper's MPC plans with a forward model
#: learned from the data, so its figures stand beside ``learned-mpc`` (not the true-model ``nmpc``).
MPC: dict[str, dict[str, tuple[float, float, float]]] = {
    "kuramoto": {"learned-mpc": (9.10e-3, 0.34, 50.0), "sedc": (8.90e-6, 14.9, 1.5)},
    "burgers": {"learned-mpc": (1.89e-1, 0.001, 30.0), "sedc": (9.80e-5, 5.01, 2.5)},
    "pendulum": {"learned-mpc": (4.33e-4, 1.01e-3, 1000.0), "sedc": (3.49e-4, 8.90e-4, 0.5)},
}

#: The jellyfish (the paper's appendix on 2-D PDE control): target loss by data fraction and
#: method (no energy is given).
JELLYFISH: dict[str, dict[str, float]] = {
    "100%": {"sedc": 1.70e-4, "decision-diffuser": 1.74e-4, "adaptdiffuser": 1.77e-4, "diffphycon": 1.77e-4},
    "20%": {"sedc": 1.75e-4, "decision-diffuser": 4.52e-4},
}

CLAIMS = {
    "gsf": "the first GSF round cuts energy by 37.7 % (burgers) and 13.0 % (kuramoto); later rounds by 4.2 % and 2.0 %",
    "rank_deficient": "DSD cuts target loss by over 70 % against joint diffusion",
    "nonaffine_mimo": "DSD 5.0e-2 against joint diffusion 8.1e-2 (target loss)",
    "swing39": "SEDC's target loss is 60.5 % lower than DecisionDiffuser's",
}
