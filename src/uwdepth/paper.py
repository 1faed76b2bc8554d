"""The paper's numbers, in one place: Amitai, Klein and Treibitz's Table I on FLSea, with its
switches and alpha per row. The report prints them beside this run's, and each claim's paper
effect is read from them (uwdepth.evaluation.claims)."""

from __future__ import annotations

# Table I's columns, in its order: Eigen's seven metrics, then BGerror.
COLUMNS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "bg_error")
TABLE = {
    "uwnet": (0.527, 1.765, 1.725, 1.961, 0.337, 0.565, 0.699, 3.9247),
    "baseline": (0.203, 1.955, 1.546, 0.245, 0.768, 0.923, 0.966, 1.381),
    "alpha": (0.186, 1.828, 1.295, 0.222, 0.793, 0.935, 0.970, 1.396),
    "corr": (0.162, 0.245, 0.661, 0.209, 0.780, 0.934, 0.974, 1.213),
    "lvw": (0.158, 0.180, 0.644, 0.218, 0.768, 0.929, 0.963, 1.795),
    "aug": (0.180, 0.366, 0.775, 0.221, 0.751, 0.924, 0.970, 1.372),
    "lvw_aug": (0.165, 0.212, 0.700, 0.227, 0.774, 0.920, 0.958, 1.714),
    "corr_aug": (0.176, 0.399, 0.859, 0.213, 0.771, 0.928, 0.974, 1.098),
    "corr_lvw": (0.156, 0.146, 0.589, 0.210, 0.775, 0.927, 0.972, 0.790),
    "full": (0.158, 0.149, 0.581, 0.208, 0.778, 0.924, 0.969, 0.783),
}
SWITCH_COLUMNS = ("L_corr", "LVW", "Aug")  # Table I's switch columns, in its order
# Each learned row's switches in Table I; its alpha is 0.15 in the baseline and 0.1 in every other.
SWITCHES = {"baseline": (), "alpha": (), "corr": ("L_corr",), "lvw": ("LVW",), "aug": ("Aug",),
            "lvw_aug": ("LVW", "Aug"), "corr_aug": ("L_corr", "Aug"), "corr_lvw": ("L_corr", "LVW"),
            "full": ("L_corr", "LVW", "Aug")}
MONODEPTH2_ALPHA, PAPER_ALPHA = 0.15, 0.1


def value(row: str, metric: str) -> float:
    """Table I's value of metric (one of COLUMNS) in row."""
    return TABLE[row][COLUMNS.index(metric)]


def pair(rows: tuple[str, str], metric: str) -> tuple[float, float]:
    """Table I's values of metric in the two rows a claim compares (first, second)."""
    return value(rows[0], metric), value(rows[1], metric)


def alpha(row: str) -> float | None:
    """The row's alpha in Table I, or None for a row it did not train with the method (UW-Net)."""
    if row not in SWITCHES:
        return None
    return MONODEPTH2_ALPHA if row == "baseline" else PAPER_ALPHA
