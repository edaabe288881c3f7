"""``driveline-rt replay``: a CAN log through the observer offline, or onto a bus in real time."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..can.logs import CanLogReader
from ..pipeline import load_runtime
from ..replay import replay_frames, write_estimates
from ..service_config import load_service_config


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="replay a CAN log offline through the observer or onto a bus",
                       description=__doc__)
    p.add_argument("log", type=Path, help="CAN log (candump -L, candump screen format, ...)")
    p.add_argument("--offline", action="store_true",
                   help="run the observer on the log as fast as possible (no bus)")
    p.add_argument("--out", type=Path, help="estimates CSV (offline)")
    p.add_argument("--observer", choices=("hybrid", "linear", "static"), default=None,
                   help="estimator (default: the config's loop.observer)")
    p.add_argument("--config", type=Path, default=None, help="service config (TOML)")
    p.add_argument("--gain-table", type=Path, default=None, help="override the config's table")
    p.add_argument("--vehicle", type=Path, default=None, help="override the config's vehicle")
    p.add_argument("--skip-bad-lines", action="store_true",
                   help="skip and count malformed log lines instead of stopping at the first")
    p.add_argument("--plot", type=Path, default=None, help="draw the estimates to FILE.png")
    p.add_argument("--interface", default=None, help="python-can interface (bus replay)")
    p.add_argument("--channel", default=None, help="CAN channel to play onto (bus replay)")
    p.set_defaults(func=_do_replay)


def _do_replay(args: argparse.Namespace) -> int:
    if not args.offline:
        from .replay_bus import play_onto_bus

        return play_onto_bus(args)
    cfg = load_service_config(args.config)
    rt = load_runtime(cfg, gain_table=args.gain_table, vehicle=args.vehicle)
    pipeline = rt.pipeline(args.observer)
    reader = CanLogReader(args.log, skip_bad_lines=args.skip_bad_lines)
    res = replay_frames(reader, pipeline, cfg.config.loop.period_s)
    if args.out:
        write_estimates(res.rows, args.out)
    c = pipeline.decoder.counters
    valid = sum(1 for r in res.rows if r[4])
    print(f"{res.frames} frames, {res.ticks} ticks ({res.duration_s:.1f} s), "
          f"{valid} valid ticks ({100.0 * valid / max(res.ticks, 1):.1f} %); "
          f"rejected {c.frames_rejected}, not available {c.not_available}, "
          f"bad lines skipped {reader.bad_lines}")
    if args.out:
        print(f"estimates written to {args.out}")
    if args.plot:
        from ..plotting import plot_replay

        plot_replay(res.rows, args.plot, title=args.log.name)
    return 0
