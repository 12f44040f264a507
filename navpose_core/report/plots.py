"""Report plots (matplotlib, Agg): AP-vs-threshold curves and the trajectory image grid (Fig. 4 style).

Convention: images (3, H, W) RGB in [-1, 1] are shown as ``(x + 1) / 2`` clipped to [0, 1].
Figures are written atomically (temp file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from torch import Tensor  # noqa: E402

from navpose_core.metrics.pose_summary import ap_grid  # noqa: E402
from navpose_core.report.evaluation import PolicyEvaluation, TrajectoryStrip  # noqa: E402


def _save(fig: "plt.Figure", path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=100, format="png")
        umask = os.umask(0o022)  # mkstemp makes 0600 files: give the report the mode a plain open() would
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def ap_curve(ev: PolicyEvaluation, axis: str, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """AP as a function of the rotation ('rot') or translation ('trans') threshold, the other unlimited."""
    if ev.ap_grid is not None:
        grid = ev.ap_grid
        if axis == "rot":
            sel = np.isfinite(grid.degrees)
            return grid.degrees[sel], np.array([grid.ap(d, None) for d in grid.degrees[sel]])
        sel = np.isfinite(grid.shifts)
        return grid.shifts[sel], np.array([grid.ap(None, s) for s in grid.shifts[sel]])
    if axis == "rot":
        g = ap_grid(ev.rotation_error_deg, ev.translation_error, ev.scores, xs, np.array([np.inf]))
        return xs, g.values[:, 0]
    g = ap_grid(ev.rotation_error_deg, ev.translation_error, ev.scores, np.array([np.inf]), xs)
    return xs, g.values[0, :]


def plot_ap_curves(evaluations: Sequence[PolicyEvaluation], axis: str, xs: np.ndarray, path: Path,
                   xlabel: str) -> Path:
    """One panel per category, one line per policy."""
    categories = list(dict.fromkeys(ev.category for ev in evaluations))
    cols = min(3, len(categories))
    rows = (len(categories) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for k, cat in enumerate(categories):
        ax = axes[k // cols][k % cols]
        for ev in evaluations:
            if ev.category != cat:
                continue
            x, y = ap_curve(ev, axis, xs)
            ax.plot(x, 100 * y, label=ev.policy)
        ax.set_title(cat)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("AP (%)")
        ax.set_ylim(0, 105)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for k in range(len(categories), rows * cols):
        axes[k // cols][k % cols].axis("off")
    fig.tight_layout()
    return _save(fig, path)


def _to_image(t: Tensor) -> np.ndarray:
    return ((t.detach().float().cpu().clamp(-1, 1) + 1) / 2).permute(1, 2, 0).numpy()


def plot_trajectories(strips: Sequence[TrajectoryStrip], path: Path, max_columns: int = 6) -> Path:
    """Rows = samples; columns = target, initial, evenly spaced intermediates, final."""
    picked: list[list[tuple[str, Tensor]]] = []
    for st in strips:
        n = len(st.frames)
        k = min(n, max_columns - 1)
        idx = sorted(set(np.linspace(0, n - 1, k).round().astype(int).tolist()))
        cells = [("target", st.target)]
        for i in idx:
            name = "initial" if i == 0 else ("final" if i == n - 1 else f"step {i}")
            cells.append((name, st.frames[i]))
        picked.append(cells)
    cols = max(len(c) for c in picked)
    fig, axes = plt.subplots(len(picked), cols, figsize=(1.6 * cols, 1.75 * len(picked)), squeeze=False)
    for r, (st, cells) in enumerate(zip(strips, picked)):
        for c in range(cols):
            ax = axes[r][c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= len(cells):
                ax.axis("off")
                continue
            name, im = cells[c]
            ax.imshow(_to_image(im))
            ax.set_title(name, fontsize=8)
            if c == 0 and st.label:
                ax.set_ylabel(st.label, fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
