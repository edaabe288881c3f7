"""Optional matplotlib figures (Agg backend, lazily imported): all else works without matplotlib."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .errors import DrivelineError


class PlottingUnavailable(DrivelineError, ImportError):
    """matplotlib is not installed; only plotting is disabled."""


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend, imported on first use.

    Raises
    ------
    PlottingUnavailable
        If matplotlib cannot be imported (install the ``plot`` extra).
    """
    try:
        import matplotlib

        matplotlib.use("Agg")  # files only: no display on a vehicle computer or CI runner
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise PlottingUnavailable(
            "plotting needs matplotlib: pip install 'driveline-rt[plot]'"
        ) from exc
    return plt


def plot_mode_shapes(
    shapes: Sequence[Sequence[float]],
    labels: Sequence[str],
    mass_names: Sequence[str],
    path: str | Path,
    title: str = "First mode eigenvector reduced to the engine side",
) -> Path:
    """Draw one line per mode shape over the masses (the paper's Fig. 1) and save it as ``path``.

    Parameters
    ----------
    shapes : sequence of (n_masses,) sequences
        Real amplitudes, e.g. :func:`driveline_rt.model.modal.first_mode_shape` of each gear.
    labels : sequence of str
        Legend entry of each shape (e.g. ``"gear 1"``).
    mass_names : sequence of str
        The x-axis tick labels.
    path : str or Path
        Output file; the format follows the suffix (``.png``).
    title : str
        Figure title.

    Returns
    -------
    Path
        ``path``.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9.0, 5.0), layout="constrained")
    try:
        x = range(len(mass_names))
        cmap = plt.get_cmap("viridis")
        n = max(len(shapes) - 1, 1)
        for i, (shape, label) in enumerate(zip(shapes, labels, strict=True)):
            ax.plot(x, shape, marker="o", color=cmap(i / n), label=label)
        ax.axhline(0.0, color="0.5", linewidth=0.8)
        ax.set_xticks(list(x), [m.replace("_", "\n") for m in mass_names])
        ax.set_ylabel("amplitude reduced to engine side / engine amplitude")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend(ncols=2, fontsize="small", loc="lower left")
        out = Path(path)
        fig.savefig(out, dpi=120)
    finally:
        plt.close(fig)
    return out


def plot_evaluation(est: dict, truth: dict, path: str | Path, title: str = "") -> None:
    """Estimated against true shaft torque, speeds and road slope over time (paper Figs. 3–4)."""
    import numpy as np

    plt = pyplot()
    panels = [("shaft_torque_nm", "shaft torque, wheel side [kN m]", 1e-3)]
    if "wheel_speed_rad_s" in est and "wheel_speed_rad_s" in truth:
        panels.append(("wheel_speed_rad_s", "wheel speed [rad/s]", 1.0))
    if "engine_speed_rad_s" in est and "engine_speed_rad_s" in truth:
        panels.append(("engine_speed_rad_s", "engine speed [rpm]", 30.0 / np.pi))
    panels.append(("road_slope_rad", "road slope [% grade]", 100.0))
    fig, axes = plt.subplots(len(panels) + 1, 1, figsize=(11, 2.3 * (len(panels) + 1)),
                             sharex=True, constrained_layout=True)
    te, tt = est["t_s"], truth["t_s"]
    valid = est["valid"].astype(bool)
    for ax, (col, label, scale) in zip(axes, panels, strict=False):
        ax.plot(tt, truth[col] * scale, color="0.2", lw=1.2, label="truth")
        y = np.where(valid, est[col], np.nan) if col == "shaft_torque_nm" else est[col]
        ax.plot(te, y * scale, color="tab:red", lw=0.9, label="estimate")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    if "in_backlash" in truth:
        bl = truth["in_backlash"].astype(bool)
        axes[0].fill_between(tt, 0, 1, where=bl, transform=axes[0].get_xaxis_transform(),
                             color="tab:orange", alpha=0.25, lw=0, label="truth in backlash")
    ax = axes[-1]
    ax.step(te, est["mode"], where="post", color="tab:blue", lw=0.9, label="mode")
    ax.step(te, valid.astype(float) * 0.9 - 1.2, where="post", color="tab:green", lw=0.9,
            label="valid")
    if "gear" in truth:
        ax2 = ax.twinx()
        ax2.step(tt, truth["gear"], where="post", color="0.5", lw=0.8)
        ax2.set_ylabel("gear")
    ax.set_yticks([-1.2, -0.3, 0, 1, 2, 3],
                  ["invalid", "valid", "contact", "backlash", "decoupled", "no input"])
    ax.set_xlabel("time [s]")
    if title:
        axes[0].set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
