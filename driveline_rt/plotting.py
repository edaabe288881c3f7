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
