"""Write the calibrated vehicle file: the base file's text with the identified values replaced.

The base file is edited line by line, so its layout and every comment of what was not touched
stay; each replaced value gets a comment with the value, its ± (1 sigma), the number of
segments and the logs, and each value that could not be identified says so and keeps its base
value. The result is re-read with the vehicle file's own loader before it is written.
"""

from __future__ import annotations

import re
from pathlib import Path

from driveline_rt.offline.calibrate import CalibrationResult
from driveline_rt.params import ELEMENT_NAMES, load_vehicle_string

_LINE = re.compile(r"^(?P<key>[A-Za-z_0-9]+)(?P<eq>\s*=\s*)(?P<value>[^#]*?)(?P<pad>\s*)"
                   r"(?P<comment>#.*)?$")


def _fmt(x: float) -> str:
    return f"{x:.6g}" if abs(x) >= 1e-3 else f"{x:.4e}"


def _find(lines: list[str], section: str, key: str) -> int | None:
    current = None
    for i, line in enumerate(lines):
        s = line.strip()
        if s.startswith("["):
            current = s.strip("[]").strip()
            continue
        m = _LINE.match(s)
        if current == section and m and m.group("key") == key:
            return i
    return None


def _edit(lines: list[str], section: str, key: str, value: str, comment: str) -> bool:
    """Replace the value of ``key``; the line's own comment (its source) is kept after ours."""
    i = _find(lines, section, key)
    if i is None:
        return False
    old = _LINE.match(lines[i].strip()).group("comment")
    lines[i] = f"{key} = {value}   # {comment}" + (f" (was: {old[1:].strip()})" if old else "")
    return True


def _note(lines: list[str], section: str, key: str, text: str, noted: set) -> None:
    """A comment line above ``key`` (once per text and section) saying what was not done."""
    i = _find(lines, section, key)
    if i is None or (section, text) in noted:
        return
    noted.add((section, text))
    lines.insert(i, f"# calibrate: {text}")


def calibrated_vehicle_text(base_text: str, res: CalibrationResult) -> str:
    """The base file's text with ``res``'s values in, and a comment on each."""
    est = res.estimates
    logs = ", ".join(Path(s).name for s in res.sources)
    lines = base_text.splitlines()

    def why(e) -> str:
        return f"{_fmt(e.value)} ± {_fmt(e.stderr)}, {e.segments} segments, from {logs}"

    def keep(key: str) -> str:
        return f"not identified ({est[key].missing}): kept from the base file"

    b = res.base
    c = res.calibrated
    noted: set = set()
    for key, section, field, old in (
            ("wheel_radius_m", "vehicle", "wheel_radius_m", b.vehicle.wheel_radius_m),
            ("mass_kg", "vehicle", "mass_kg", b.vehicle.mass_kg),
            ("rolling_resistance", "vehicle", "rolling_resistance", b.vehicle.rolling_resistance),
            ("drag_area_m2", "vehicle", "drag_area_m2", b.vehicle.drag_area_m2),
            ("engine_inertia_kg_m2", "inertias_kg_m2", "engine", b.inertias_kg_m2.engine),
            ("backlash_half_rad", "backlash", "half_rad", b.backlash.half_rad)):
        e = est[key]
        if e.ok and _value_of(c, section, field) != old:
            _edit(lines, section, field, _fmt(_value_of(c, section, field)),
                  f"calibrated: {why(e)}; base {_fmt(old)}")
        elif e.ok:
            _note(lines, section, field, f"{key} identified {why(e)}, not applied (<= 0)", noted)
        else:
            _note(lines, section, field, f"{key} {keep(key)}", noted)
    s = est["stiffness_scale"]
    first = ELEMENT_NAMES[0]
    if s.ok:
        for name in ELEMENT_NAMES:
            old = getattr(b.stiffness_nm_rad, name)
            _edit(lines, "stiffness_nm_rad", name, _fmt(getattr(c.stiffness_nm_rad, name)),
                  f"calibrated: base {_fmt(old)} x stiffness_scale")
        _note(lines, "stiffness_nm_rad", first, f"stiffness_scale {why(s)}", noted)
        torques = ", ".join(_fmt(v) for v in c.clutch_damper.torque_nm)
        _edit(lines, "clutch_damper", "torque_nm", f"[{torques}]",
              f"calibrated: base curve x stiffness_scale {_fmt(s.value)}")
    else:
        _note(lines, "stiffness_nm_rad", first,
              f"stiffness_scale {keep('stiffness_scale')} (every stiffness below)", noted)
    errs = est["gear_ratio_errors"]
    if errs.ok and c.transmission.gear_ratios != b.transmission.gear_ratios:
        ratios = ", ".join(_fmt(v) for v in c.transmission.gear_ratios)
        fixed = ", ".join(str(g) for g in errs.detail.get("outlier_gears", ()))
        _edit(lines, "transmission", "gear_ratios", f"[{ratios}]",
              f"calibrated: gear(s) {fixed} corrected by their measured speed ratio, from {logs}")
    header = [f"# Calibrated by `driveline-rt calibrate` from {logs} "
              f"({res.duration_s:.0f} s of log) on the base file {b.name}."]
    m1 = est["mode1_hz"]
    if m1.ok:
        header.append("# First driveline mode measured (Hz): " + ", ".join(
            f"gear {g} {v:.2f} ± {m1.stderr[g]:.2f}" for g, v in sorted(m1.value.items())))
    if errs.ok:
        header.append("# Gear ratio errors (measured / file - 1): " + ", ".join(
            f"gear {g} {100 * v:+.2f} %" for g, v in sorted(errs.value.items())))
    tb = est["torque_bias_nm"]
    if tb.ok:
        header.append(f"# EEC1 torque bias {tb.value:+.1f} ± {tb.stderr:.1f} N m "
                      f"({tb.segments} segments): the vehicle file has no field for it; it is "
                      "what the engine claims beyond the engine loss above.")
    else:
        header.append(f"# EEC1 torque bias: not identified ({tb.missing}).")
    text = "\n".join(header + lines) + "\n"
    load_vehicle_string(text, "calibrated vehicle file")  # fails loudly on a bad edit
    return text


def _value_of(p, section: str, field: str) -> float:
    return float(getattr(getattr(p, section), field))


def write_calibrated_vehicle(base_path: Path, res: CalibrationResult, out: Path) -> None:
    text = calibrated_vehicle_text(Path(base_path).read_text(encoding="utf-8"), res)
    Path(out).write_text(text, encoding="utf-8")
