"""Figures of an evaluation: barrier values and actions over an episode, a rendered frame, and heat
maps of summary values over env × policy (:func:`plot_heatmaps`).

Needs the ``plot`` extra (matplotlib); figures are drawn off-screen (Agg backend).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safe_envs.evaluation.runner import Trace

__all__ = ["plot_heatmaps", "plot_trace", "pyplot", "save_frame"]


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the off-screen Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_trace(
    path: str | Path, title: str, traces: Mapping[str, Trace], barrier_names: Sequence[str]
) -> Path:
    """Plot ``h`` (true state, top) and the actions (bottom) of labelled episodes into ``path``.

    Labels ending in ``"on"`` (``"max, shield on"``: shielded runs) are drawn solid, with the requested
    action dotted; the others dashed.
    """
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, tr in traces.items():
        shielded = label.endswith("on")
        style = "-" if shielded else "--"
        for j in range(tr.h.shape[1]):
            axes[0].plot(tr.t, tr.h[:, j], style, label=f"{barrier_names[j]} ({label})")
        for j in range(tr.u.shape[1]):
            axes[1].plot(tr.t[1:], tr.u[:, j], style, label=f"u{j} applied ({label})")
        if shielded:
            for j in range(tr.u_req.shape[1]):
                axes[1].plot(tr.t[1:], tr.u_req[:, j], ":", label=f"u{j} requested ({label})")
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[0].set_ylabel("h (true state)")
    axes[0].legend(fontsize=7)
    axes[1].set_ylabel("action")
    axes[1].set_xlabel("step")
    axes[1].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def save_frame(path: str | Path, frame: np.ndarray) -> Path:
    """Save an ``rgb_array`` frame (``(H, W, 3)`` uint8) as an image."""
    path = Path(path)
    pyplot().imsave(path, np.asarray(frame))
    return path


def plot_heatmaps(
    path: str | Path,
    rows: Sequence[Mapping[str, Any]],
    panels: Mapping[str, str],
    row_key: str = "env",
    col_key: str = "policy",
    title: str | None = None,
) -> Path:
    """One heat map per entry of ``panels`` (summary key → panel title), cells ``row_key`` ×
    ``col_key`` in order of first appearance, each annotated with its value (fractions in [0, 1],
    colour scale 0 … 1; a missing combination is grey).

    Example: the any-policy figure, ``panels={"violation_rate": "violating episodes",
    "relaxed_fraction": "relaxed steps"}``.
    """
    if not rows:
        raise ValueError("rows must hold at least one summary row")
    row_names = list(dict.fromkeys(str(r[row_key]) for r in rows))
    col_names = list(dict.fromkeys(str(r[col_key]) for r in rows))
    plt = pyplot()
    fig, axes = plt.subplots(
        1,
        len(panels),
        figsize=(0.9 * len(col_names) * len(panels) + 3.0, 0.45 * len(row_names) + 1.8),
        squeeze=False,
    )
    for ax, (key, label) in zip(axes[0], panels.items(), strict=True):
        grid = np.full((len(row_names), len(col_names)), np.nan)
        for r in rows:
            grid[row_names.index(str(r[row_key])), col_names.index(str(r[col_key]))] = float(r[key])
        cmap = plt.get_cmap("Reds").with_extremes(bad="0.85")
        ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=0.0, vmax=1.0, aspect="auto")
        for (i, j), v in np.ndenumerate(grid):
            if np.isfinite(v):
                ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=7, color="w" if v > 0.6 else "k")
        ax.set_xticks(range(len(col_names)), col_names, rotation=30, ha="right", fontsize=8)
        ax.set_yticks(range(len(row_names)), row_names if ax is axes[0][0] else [], fontsize=8)
        ax.set_title(label, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
