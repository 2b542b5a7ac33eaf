"""What the reports of sweeps and studies share: their error, Student's t, matplotlib."""

from __future__ import annotations

import math
from typing import Any

# Student's t, two-sided 95 %, by degrees of freedom; beyond the table the normal 1.96.
_T95 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
        2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
        2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


class ReportError(Exception):
    """The directory holds no sweep results (or they are unreadable)."""


_LEGEND_INSIDE_CHARS = 30  # longer series labels go below the axes


def t95(n: int) -> float:
    """The two-sided 95 % quantile of Student's t for a mean over n samples."""
    if n < 2:
        return math.nan
    return _T95[n - 2] if n - 2 < len(_T95) else 1.96


def pyplot():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def legend(ax: Any) -> None:
    """Inside the axes; below them when the labels are long (they would hide the lines)."""
    labels = ax.get_legend_handles_labels()[1]
    if max((len(label) for label in labels), default=0) > _LEGEND_INSIDE_CHARS:
        ax.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.16),
                  frameon=False)
    else:
        ax.legend()


