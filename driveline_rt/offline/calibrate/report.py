"""The Markdown report of a calibration, with its plots (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from driveline_rt.offline.calibrate import KEYS, CalibrationResult
from driveline_rt.offline.calibrate.signals import LogSignals

_WHAT = {
    "wheel_radius_m": "effective rolling radius [m]",
    "gear_ratio_errors": "gear ratio error, measured / file - 1",
    "mass_kg": "gross mass [kg]",
    "rolling_resistance": "rolling resistance c_r [-]",
    "drag_area_m2": "drag area c_w A [m²]",
    "mode1_hz": "first driveline mode [Hz]",
    "stiffness_scale": "factor on the file's stiffnesses [-]",
    "backlash_half_rad": "backlash half size, wheel side [rad]",
    "torque_bias_nm": "EEC1 torque offset [N m]",
    "engine_inertia_kg_m2": "engine inertia incl. flywheel [kg m²]",
}


def _cell(v, se) -> str:
    if isinstance(v, dict):
        return "<br>".join(f"gear {g}: {v[g]:.5g} ± {se[g]:.2g}" for g in sorted(v))
    return f"{v:.5g} ± {se:.2g}"


def _base_value(res: CalibrationResult, key: str) -> str:
    b = res.base
    return {"wheel_radius_m": f"{b.vehicle.wheel_radius_m:.5g}",
            "mass_kg": f"{b.vehicle.mass_kg:.5g}",
            "rolling_resistance": f"{b.vehicle.rolling_resistance:.5g}",
            "drag_area_m2": f"{b.vehicle.drag_area_m2:.5g}",
            "stiffness_scale": "1",
            "backlash_half_rad": f"{b.backlash.half_rad:.5g}",
            "torque_bias_nm": "0",
            "engine_inertia_kg_m2": f"{b.inertias_kg_m2.engine:.5g}"}.get(key, "")


def write_report(res: CalibrationResult, signals: list[LogSignals], path: Path,
                 plot_dir: Path) -> list[Path]:
    """Write the report to ``path`` and its plots into ``plot_dir``; the plot paths."""
    plot_dir.mkdir(parents=True, exist_ok=True)
    plots = _plots(res, plot_dir, Path(path).stem)
    logs = ", ".join(f"`{Path(s).name}`" for s in res.sources)
    out = [f"# Calibration of `{res.base.name}` from {logs}", "",
           f"{res.duration_s:.0f} s of log. Values ± 1 sigma; *segments*: how many steady "
           "stretches, steps, reversals or idle phases each came from.", "",
           "| key | what | base file | identified | segments | notes |",
           "| --- | --- | ---: | ---: | ---: | --- |"]
    for k in KEYS:
        e = res.estimates[k]
        val = _cell(e.value, e.stderr) if e.ok else "**not identified**"
        notes = "; ".join(e.notes) if e.ok else e.missing or ""
        out.append(f"| `{k}` | {_WHAT[k]} | {_base_value(res, k)} | {val} | {e.segments} | "
                   f"{notes} |")
    out.append("")
    rel = Path(plot_dir)
    try:
        rel = Path(plot_dir).resolve().relative_to(Path(path).resolve().parent)
    except ValueError:
        pass
    for title, p in plots:
        out += [f"## {title}", "", f"![{title}]({rel / p.name})", ""]
    Path(path).write_text("\n".join(out), encoding="utf-8")
    return [p for _, p in plots]


def _plots(res: CalibrationResult, d: Path, stem: str) -> list[tuple[str, Path]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    est = res.estimates
    made = []
    r = est["wheel_radius_m"]
    if "per_gear" in r.detail:
        r_val = r.value if r.ok else res.base.vehicle.wheel_radius_m
        fig, ax = plt.subplots(figsize=(8, 4))
        for g, ds in sorted(r.detail["per_gear"].items()):
            n0 = res.base.total_ratio(g)
            for dd in ds:
                ax.plot(dd["t_s"], 100 * (dd["samples"] / (n0 * res.base.vehicle.wheel_radius_m
                                                          / r_val) - 1), ".", ms=2,
                        label=f"gear {g}")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel("log time [s]")
        ax.set_ylabel("ω_e/ω_w / (i_tr i_D r_base/r) − 1 [%]")
        ax.set_title(f"speed ratio in steady contact, r = {r_val:.4f} m"
                     + ("" if r.ok else " (the base file's: not identified)"))
        ax.legend(markerscale=5)
        made.append(("Speed ratio per gear", _save(fig, d / f"{stem}_speed_ratio.png")))
    m = est["mass_kg"]
    if m.ok:
        fig, ax = plt.subplots(figsize=(8, 4))
        t = m.detail["t_s"]
        ax.plot(t, m.detail["y"] / 1e3, ".", ms=2, label="drive torque − chain inertia − losses")
        ax.plot(t, m.detail["fit"] / 1e3, ".", ms=2,
                label=f"m r² ω̇ + grade window, m = {m.value:.0f} kg")
        ax.set_xlabel("log time [s]")
        ax.set_ylabel("torque at the wheels [kN m]")
        ax.set_title("mass fit (low-passed below mode 1)")
        ax.legend(markerscale=5)
        made.append(("Mass fit", _save(fig, d / f"{stem}_mass.png")))
    m1 = est["mode1_hz"]
    if m1.ok:
        fits = [f for fs in m1.detail["fits"].values() for f in fs][:8]
        fig, axes = plt.subplots(len(fits), 1, figsize=(8, 1.8 * len(fits)), squeeze=False)
        for ax, f in zip(axes[:, 0], fits, strict=True):
            ax.plot(f["t"], f["y"], ".", ms=2, label="engine speed")
            ax.plot(f["t"], f["fit"], "-", lw=1,
                    label=f"gear {f['gear']}, t = {f['t0_s']:.1f} s: {f['f_hz']:.2f} Hz")
            ax.legend(fontsize=7, loc="upper right")
            ax.set_ylabel("rad/s")
        axes[-1, 0].set_xlabel("time after the step [s]")
        made.append(("Mode-1 oscillation fits", _save(fig, d / f"{stem}_mode1.png")))
    b = est["backlash_half_rad"]
    if b.ok:
        events = b.detail["events"][:8]
        fig, axes = plt.subplots(len(events), 1, figsize=(8, 1.8 * len(events)), squeeze=False)
        for ax, ev in zip(axes[:, 0], events, strict=True):
            ax.plot(ev["t"], ev["model"], "-", lw=1, label="twist − T/k (θ_b)")
            for lv in ev["levels"]:
                ax.axhline(lv, color="k", lw=0.6, ls="--")
            ax.set_ylabel("rad")
            ax.legend([f"gear {ev['gear']}, t = {ev['t0_s']:.1f} s: "
                       f"α = {ev['alpha_eff_rad']:.4f} rad (file {ev['half_rad']:.4f})"],
                      fontsize=7, loc="upper right")
        axes[-1, 0].set_xlabel("time from the torque change [s]")
        made.append(("Reversals used for the backlash", _save(fig, d / f"{stem}_backlash.png")))
    rr = est["rolling_resistance"]
    if rr.ok:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(rr.detail["v_m_s"], np.asarray(rr.detail["force_n"]) / 1e3, ".", ms=2)
        ax.set_xlabel("speed [m/s]")
        ax.set_ylabel("road load [kN]")
        ax.set_title("coast-down in neutral")
        made.append(("Coast-down", _save(fig, d / f"{stem}_coast.png")))
    return made


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
