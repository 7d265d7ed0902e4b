"""Figure styling shared by the tracking and report figures: titles, axis labels with units, and series
that stay visible when they coincide (each controller has its own marker, line style and z-order, drawn
semi-transparent, so HAARN INT8 on top of FP32 still shows both)."""
from __future__ import annotations

from typing import Sequence

#: the by-altitude figures logged as per-altitude metrics (``by_alt.<figure>``, step = altitude in m)
ALTITUDE_FIGURES = ("ete_g_per_w", "thrust_loss_pct", "motor_temp_peak_c")
FIGURE_LABELS = {"ete_g_per_w": "ETE (g/W)", "thrust_loss_pct": "thrust loss (%)",
                 "motor_temp_peak_c": "peak motor temperature (°C)"}

STYLES = ("-", "--", "-.", ":")
MARKERS = ("o", "s", "^", "D", "v", "x", "P", "*")


def series_style(i: int, markers: bool = True) -> dict:
    """Distinct style of the i-th series: line style and marker, each later series drawn on top, thinner
    and with smaller markers, so that a series lying exactly on another one still shows around it."""
    k = i % 8
    style = {"ls": STYLES[i % len(STYLES)], "alpha": 0.9, "zorder": 2 + k, "lw": max(3.2 - 0.4 * k, 0.8)}
    if markers:
        style.update(marker=MARKERS[i % len(MARKERS)], markersize=max(10 - 1.2 * k, 3))
    return style


def altitude_figure(table, figures: Sequence[str] | None = None, title: str = "Closed-loop figures by altitude"):
    """One panel per figure against altitude, one line per controller (``tracking.altitude_table`` frame)."""
    import matplotlib  # lazy: matplotlib costs ~0.7 s to import; only drawing a figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib costs ~0.7 s to import; only drawing a figure needs it

    figures = [f for f in (figures or ALTITUDE_FIGURES) if f in table.columns]
    fig, axes = plt.subplots(1, max(len(figures), 1), figsize=(4.6 * max(len(figures), 1), 4.0), squeeze=False)
    for ax, f in zip(axes[0], figures):
        for i, (ctrl, d) in enumerate(table.groupby("controller", sort=True)):
            d = d.sort_values("alt_m")
            ax.plot(d["alt_m"], d[f], label=ctrl, **series_style(i))
        ax.set_title(FIGURE_LABELS.get(f, f).split(" (")[0] + " vs altitude")
        ax.set_xlabel("altitude (m)")
        ax.set_ylabel(FIGURE_LABELS.get(f, f))
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return fig
