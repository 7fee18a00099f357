"""`hil identify --plot`: measured against model, and the residual, in the report's style (PNG).

One pair of panels per compared signal: the logged signal with the model's output over it (the
fitted window shaded when it is not the whole log), then measured minus model beneath it, each
titled with its fit. The input of a transfer-function fit goes on top.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.report.figures import _draw, _new_figure

MEASURED = {"color": "tab:blue", "linewidth": 0.9, "label": "measured"}
MODEL = {"color": "tab:red", "linewidth": 1.3, "linestyle": "--", "label": "model"}


@dataclass(frozen=True)
class Trace:
    """One compared signal: its name and unit, times [s], measured and model values, the fit %."""

    name: str
    unit: str
    t: np.ndarray
    measured: np.ndarray
    model: np.ndarray
    fit: float


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def fit_figure(path: Path, title: str, traces: Sequence[Trace], window: tuple[float, float] | None = None,
               input_trace: tuple[str, str, np.ndarray, np.ndarray] | None = None) -> Path:
    """Write the figure to `path`: the input (if given), then per trace measured vs model and the residual."""
    rows = 2 * len(traces) + (input_trace is not None)

    def make():
        fig = _new_figure(8.0, 1.6 + 1.75 * rows)
        axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
        fig.suptitle(title)
        i = 0
        if input_trace is not None:
            name, unit, t, u = input_trace
            axes[0].plot(t, u, color="black", linewidth=1.0)
            axes[0].set_ylabel(_label(name, unit))
            axes[0].set_title("input")
            i = 1
        for tr in traces:
            top, bottom = axes[i], axes[i + 1]
            top.plot(tr.t, tr.measured, **MEASURED)
            top.plot(tr.t, tr.model, **MODEL)
            top.set_ylabel(_label(tr.name.split(".")[-1], tr.unit))
            top.set_title(f"{tr.name}: fit {tr.fit:.2f} %")
            top.legend(loc="best")
            bottom.plot(tr.t, tr.measured - tr.model, color="tab:gray", linewidth=0.8)
            bottom.axhline(0.0, color="black", linewidth=0.6)
            bottom.set_ylabel(_label("residual", tr.unit))
            i += 2
        if window is not None:
            for ax in axes:
                ax.axvspan(window[0], window[1], color="#d6efd0", alpha=0.35, linewidth=0, zorder=0)
        axes[-1].set_xlabel("Time [s]")
        return fig

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)  # --plot figs/fit.png: the folder made, as --out folders are
    return _draw(make, path)


__all__ = ["Trace", "fit_figure"]
