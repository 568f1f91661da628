"""Host-side analysis of sweep results: learning curves and paper-style figures."""

from acerjax.analysis.curves import (
    CURVE_COLUMNS,
    SettingCurves,
    geometric_mean,
    learning_curves,
    read_curves_csv,
)
from acerjax.analysis.figures import plot_sweep

__all__ = [
    "CURVE_COLUMNS",
    "SettingCurves",
    "geometric_mean",
    "learning_curves",
    "plot_sweep",
    "read_curves_csv",
]
