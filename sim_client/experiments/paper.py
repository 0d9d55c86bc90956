"""The paper's numbers the reports compare against, written once (Table I, section VI-B,
Table II, Fig. 6). The report texts are formatted from these; nothing restates them.
"""

from __future__ import annotations

#: the paper's chosen Koopman model, as our leaderboard spells it
KOOPMAN = "Koopman-PA (Poly3+Cross+Trig)"

#: Table I columns (next-step error on the validation set), in the order of every row below
TABLE_I_COLUMNS: tuple[str, ...] = (
    "rmse_phys", "train_time_s", "lift_dim", "rmse_pos", "rmse_vel", "rmse_px", "rmse_py",
    "rmse_yaw", "rmse_vx", "rmse_vy", "rmse_wz",
)
# Row names as our leaderboard spells them: the paper's "Linear" / "MLP" are the NP variants.
TABLE_I: dict[str, tuple[float | None, ...]] = {
    "Koopman-PA (Poly3+Cross+Trig)":
        (0.1616, 0.59, 72, 0.0950, 0.0871, 0.0928, 0.0971, 0.1348, 0.0714, 0.1003, 0.3246),
    "Koopman-PA (Poly2+Cross+Trig)":
        (0.1621, 0.55, 64, 0.0950, 0.0869, 0.0928, 0.0972, 0.1380, 0.0715, 0.1000, 0.3247),
    "Koopman-PA (Poly3+Cross)":
        (0.1622, 0.43, 56, 0.0949, 0.0871, 0.0927, 0.0972, 0.1386, 0.0716, 0.1001, 0.3247),
    "Koopman-NP (Poly3+Cross+Trig)":
        (0.1697, 0.34, 49, 0.0978, 0.1123, 0.0942, 0.1012, 0.1378, 0.0729, 0.1410, 0.3309),
    "Koopman-NP (Poly2+Cross+Trig)":
        (0.1702, 0.28, 43, 0.0978, 0.1122, 0.0942, 0.1013, 0.1409, 0.0729, 0.1409, 0.3311),
    "Koopman-NP (Poly3+Cross)":
        (0.1702, 0.24, 37, 0.0978, 0.1122, 0.0941, 0.1013, 0.1414, 0.0731, 0.1408, 0.3308),
    "Linear-PA":
        (0.1762, 0.016, None, 0.1439, 0.0894, 0.1404, 0.1473, 0.1429, 0.0739, 0.1026, 0.3294),
    "Linear-NP":
        (0.1821, 0.007, None, 0.1449, 0.1135, 0.1404, 0.1493, 0.1436, 0.0740, 0.1424, 0.3326),
    "Component-Wise Linear":
        (0.1831, 0.016, None, 0.1450, 0.1136, 0.1404, 0.1493, 0.1440, 0.0743, 0.1425, 0.3354),
    "MLP-PA":
        (0.1974, 296.4, None, 0.1888, 0.1207, 0.2024, 0.1741, 0.1503, 0.1075, 0.1326, 0.3329),
    "MLP-NP":
        (0.1987, 298.2, None, 0.1852, 0.1310, 0.2059, 0.1619, 0.1408, 0.0986, 0.1568, 0.3378),
    "Integrator":
        (0.2888, None, None, 0.1753, 0.1725, 0.1775, 0.1731, 0.2355, 0.1537, 0.1894, 0.5693),
}


def table_i(model: str, column: str) -> float:
    """One Table I cell that the paper gives (a KeyError/TypeError names a missing one)."""
    value = TABLE_I[model][TABLE_I_COLUMNS.index(column)]
    assert value is not None, (model, column)
    return float(value)


# Section VI-B, after 12 steps (6 s): RMSE_pos and RMSE_phys of the paper's models.
TWELVE_STEP_POS: dict[str, float] = {KOOPMAN: 0.188, "Linear-PA": 0.374, "MLP-PA": 0.668}
TWELVE_STEP_PHYS: dict[str, float] = {KOOPMAN: 0.123, "Linear-PA": 0.197, "MLP-PA": 0.370}
#: the MLP's training epochs the service defaults to (the paper's MLP baseline)
MLP_EPOCHS = 400

# Table II, total row (section VI-D): success rate, mean and max violation (m).
TABLE_II_TOTAL: dict[str, tuple[float, float | None, float | None]] = {
    "Koopman PA": (0.96, 0.0043, 0.0281),
    "Linear PA": (0.86, None, None),
    "Integrator": (0.60, None, None),
}

# Fig. 6 / section VI-C: mean distance from the path (m), and how much better the Koopman
# model tracks than the second best (Linear NP), per shape; the MLP's NLP step time.
FIG6_KOOPMAN_DISTANCE: dict[str, float] = {"square": 0.050, "circle": 0.048}
FIG6_BETTER_THAN_SECOND: dict[str, float] = {"square": 0.138, "circle": 0.357}
FIG6_MLP_STEP_S = 1.2
FIG6_MLP_SLOWER = 25
