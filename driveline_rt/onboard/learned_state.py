"""The observer's learned values across restarts: one small JSON state file, written atomically.

The file holds what ``HybridObserver.learned()`` returns (the backlash half-size, the
speed-ratio errors, EEC1's offset and scale, the engine inertia's error and how sure the filter
of those last three was) and the hash of the vehicle file they were learned with; a file made for
another vehicle file is ignored, so a changed vehicle file starts from its own values. The
state is ours, not the user's configuration: a missing, unreadable or malformed file is logged
and the observer starts from the vehicle file, never a reason to refuse to run.

Under systemd the unit's ``StateDirectory=driveline-rt`` creates ``/var/lib/driveline-rt`` and
sets ``$STATE_DIRECTORY``; ``files.state`` of the service config overrides the path.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)

FORMAT = "driveline-rt-learned/1"
FILE_NAME = "learned.json"
#: How often the service writes the state file while it runs (and once at stop).
SAVE_INTERVAL_S = 60.0


def default_state_path(configured: str, config_path: Path,
                       environ: dict[str, str] | None = None) -> Path | None:
    """``files.state`` if set (relative to the config file), else ``$STATE_DIRECTORY/learned.json``
    (the first directory if systemd lists several), else None: nothing is kept."""
    if configured:
        p = Path(configured)
        return p if p.is_absolute() else (config_path.parent / p)
    env = os.environ if environ is None else environ
    state_dir = env.get("STATE_DIRECTORY", "")
    if not state_dir:
        return None
    return Path(state_dir.split(":")[0]) / FILE_NAME


def load_learned(path: Path, vehicle_hash: str) -> dict | None:
    """The learned values of ``path`` if it was written for ``vehicle_hash``, else None."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        log.warning("%s: state file not readable (%s); starting from the vehicle file", path, exc)
        return None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        log.warning("%s: not a %s state file; starting from the vehicle file", path, FORMAT)
        return None
    if data.get("vehicle_hash") != vehicle_hash:
        log.info("%s: learned for another vehicle file; starting from this one's", path)
        return None
    learned = data.get("learned")
    if not isinstance(learned, dict) or not all(map(_well_formed, learned.values())):
        log.warning("%s: learned values malformed; starting from the vehicle file", path)
        return None
    return {str(k): v if isinstance(v, list) else float(v) for k, v in learned.items()}


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _well_formed(v: object) -> bool:
    """A number, or a list of numbers and nulls (per gear: null for a gear not driven yet)."""
    if isinstance(v, list):
        return all(e is None or _is_number(e) for e in v)
    return _is_number(v)


def save_learned(path: Path, vehicle_hash: str, learned: dict) -> bool:
    """Write atomically (temporary file in the same directory, fsync, rename); False, and a
    warning, if it cannot be written: losing the state only costs relearning."""
    payload = json.dumps({"format": FORMAT, "vehicle_hash": vehicle_hash,
                          "learned": learned}, indent=1, sort_keys=True) + "\n"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(payload)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:
        log.warning("%s: cannot write the state file: %s", path, exc)
        return False
    return True
