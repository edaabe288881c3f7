"""Bulk candump -L reading (``can/bulk.py``) replays exactly what the streaming reader replays.

The logs are full-bus traffic around a simulated tip-in (most lines are identifiers nobody
reads) with the edge cases of ``files/replay_edge_frames.log`` mixed in (error, remote, wrong
source, wrong DLC, BAM); small blocks make every block boundary, the streaming fallback for a
block with an unusual line, and the "last frame is always read" rule happen many times.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import pytest
from simcache import simulate_cached

from driveline_rt.analysis.bench import traffic
from driveline_rt.can.bulk import BulkCandumpReader
from driveline_rt.can.logs import CanLogReader
from driveline_rt.errors import LogFormatError
from driveline_rt.offline.replay import replay_frames
from driveline_rt.offline.simulate import LOG_EPOCH_S
from driveline_rt.onboard.pipeline import LoadedRuntime, load_runtime
from driveline_rt.service_config import load_service_config

ROOT = Path(__file__).resolve().parents[1]
EDGE_FRAMES = Path(__file__).parent / "files" / "replay_edge_frames.log"


@pytest.fixture(scope="module")
def runtime() -> LoadedRuntime:
    return load_runtime(load_service_config(ROOT / "config" / "service.toml"))


@pytest.fixture(scope="module")
def bus_lines(shared_dir) -> list[str]:
    """Time-ordered candump -L lines of 6 s of full bus, without the edge cases."""
    _, _, frames = simulate_cached(ROOT / "config" / "scenarios" / "tipin_gear4.toml")
    frames = [f for f in frames if f.t_s < 6.0]
    other = traffic.other_traffic(shared_dir / "data" / "real-truck" / "normal-drive.log")
    sched = traffic.full_bus(frames, 6.0, 6.0, other=other)
    return [f"({LOG_EPOCH_S + f.t_s:.6f}) vcan0 {f.can_id:08X}#{f.data.hex().upper()}\n"
            for f in sched.frames()]


@pytest.fixture(scope="module")
def edge_log(tmp_path_factory, bus_lines) -> Path:
    timed = [(float(s.split(")", 1)[0][1:]), s) for s in bus_lines]
    for line in EDGE_FRAMES.read_text(encoding="ascii").splitlines():
        if line.startswith("("):
            stamp, rest = line.split(" ", 1)
            t = LOG_EPOCH_S + float(stamp[1:-1])
            timed.append((t, f"({t:.6f}) {rest}\n"))
    timed.sort(key=lambda x: x[0])
    path = tmp_path_factory.mktemp("bulk") / "edge.log"
    path.write_text("".join(s for _, s in timed), encoding="ascii")
    return path


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory, bus_lines) -> Path:
    # ends with frames nobody reads: the last one must still be replayed
    tail = [f"({LOG_EPOCH_S + 6.0 + 0.001 * k:.6f}) vcan0 18FEF100#F7FFFFFFFFFFFFFF\n"
            for k in range(1, 4)]
    path = tmp_path_factory.mktemp("bulk") / "clean.log"
    path.write_text("".join(bus_lines + tail), encoding="ascii")
    return path


def _replay(reader, runtime: LoadedRuntime, *, bulk_decode: bool = True):
    pipe = runtime.pipeline()
    res = replay_frames(reader, pipe, runtime.config.config.loop.period_s,
                        bulk_decode=bulk_decode)
    return res, pipe.decoder.counters


def _assert_same_replay(path: Path, runtime: LoadedRuntime, **bulk_kwargs) -> BulkCandumpReader:
    stream = CanLogReader(path)
    bulk = BulkCandumpReader(path, **bulk_kwargs)
    # the reference is the streaming path: each frame parsed and decoded on its own by feed
    ref, ref_counters = _replay(stream, runtime, bulk_decode=False)
    got, got_counters = _replay(bulk, runtime)
    assert len(got.rows) == len(ref.rows) > 500
    for k, (a, b) in enumerate(zip(got.rows, ref.rows, strict=True)):
        assert repr(a) == repr(b), f"row {k}: {a!r} != {b!r}"
    assert (got.frames, got.ticks, got.t_origin, got.duration_s) == (
        ref.frames, ref.ticks, ref.t_origin, ref.duration_s)
    assert got_counters == ref_counters
    assert (bulk.remote_frames, bulk.bad_lines) == (stream.remote_frames, stream.bad_lines)
    return bulk


def test_a_clean_full_bus_log_is_read_in_bulk_with_the_same_frames_and_estimates(
        clean_log, runtime):
    keep = runtime.pipeline().decoder.reads
    stream, bulk = CanLogReader(clean_log), BulkCandumpReader(clean_log)
    assert list(bulk.iter_kept(keep)) == list(stream.iter_kept(keep))
    assert bulk.skipped_frames == stream.skipped_frames > 0.8 * bulk.bulk_lines
    assert bulk.streamed_lines == 0
    reader = _assert_same_replay(clean_log, runtime)
    assert reader.streamed_lines == 0


@pytest.mark.parametrize("block_bytes", [1 << 21, 4096, 700])
def test_edge_frames_and_small_blocks_replay_row_for_row_like_the_streaming_reader(
        edge_log, runtime, block_bytes):
    reader = _assert_same_replay(edge_log, runtime, block_bytes=block_bytes)
    assert reader.streamed_lines == 0, "error, remote, 11-bit frames need no fallback"


@pytest.mark.parametrize("block_bytes", [4096, 700])
def test_blocks_with_tabs_go_to_the_streaming_parser_and_replay_the_same(
        edge_log, runtime, tmp_path, block_bytes):
    lines = edge_log.read_text(encoding="ascii").splitlines(keepends=True)
    for k in range(0, len(lines), 997):  # str.split() takes a tab; the bulk path does not
        lines[k] = lines[k].replace(" ", "\t", 2)
    tabbed = tmp_path / "tabbed.log"
    tabbed.write_text("".join(lines), encoding="ascii")
    reader = _assert_same_replay(tabbed, runtime, block_bytes=block_bytes)
    assert reader.bulk_lines > reader.streamed_lines > 0, "both paths exercised"


def test_a_gzipped_log_is_read_in_bulk_too(clean_log, runtime, tmp_path):
    gz = tmp_path / "clean.log.gz"
    gz.write_bytes(gzip.compress(clean_log.read_bytes()))
    reader = _assert_same_replay(gz, runtime, block_bytes=8192)
    assert reader.streamed_lines == 0 and reader.bulk_lines > 1000


def test_a_bad_line_names_the_same_file_and_line_or_is_skipped_and_counted_the_same(
        clean_log, runtime, tmp_path):
    lines = clean_log.read_text(encoding="ascii").splitlines(keepends=True)
    k = next(k for k in range(2345, len(lines)) if " 0CF00400#" in lines[k])  # EEC1: read
    lines[k] = lines[k].replace("#", "#ZZ")
    bad = tmp_path / "bad.log"
    bad.write_text("".join(lines), encoding="ascii")
    keep = runtime.pipeline().decoder.reads
    with pytest.raises(LogFormatError) as stream_err:
        list(CanLogReader(bad).iter_kept(keep))
    with pytest.raises(LogFormatError) as bulk_err:
        list(BulkCandumpReader(bad, block_bytes=8192).iter_kept(keep))
    assert str(bulk_err.value) == str(stream_err.value)
    assert f"bad.log:{k + 1}:" in str(bulk_err.value)
    stream = CanLogReader(bad, skip_bad_lines=True)
    bulk = BulkCandumpReader(bad, skip_bad_lines=True, block_bytes=8192)
    ref, _ = _replay(stream, runtime, bulk_decode=False)
    got, _ = _replay(bulk, runtime)
    assert [repr(r) for r in got.rows] == [repr(r) for r in ref.rows]
    assert bulk.bad_lines == stream.bad_lines == 1 and got.frames == ref.frames


def test_other_formats_go_to_the_streaming_reader_unchanged(shared_dir, runtime):
    real_log = shared_dir / "data" / "real-truck" / "normal-drive.log"
    reader = _assert_same_replay(real_log, runtime)
    assert reader.format == "candump-screen" and reader.bulk_lines == 0


def test_kept_lines_in_other_spellings_are_parsed_as_the_line_parser_does(clean_log, runtime,
                                                                          tmp_path):
    # the bulk parser takes only candump's own spelling; lower-case hex, other decimals, an
    # extra token or a longer timestamp must give the line parser's frames all the same
    lines = clean_log.read_text(encoding="ascii").splitlines(keepends=True)
    kept = [k for k, s in enumerate(lines) if " 0CF00400#" in s or " 18FEF100#" in s]
    for n, k in enumerate(kept[::37]):
        stamp, chan, frame = lines[k].split()
        variant = n % 4
        if variant == 0:
            lines[k] = f"{stamp} {chan} {frame.lower()}\n"
        elif variant == 1:
            lines[k] = f"{stamp[:-2]}) {chan} {frame}\n"  # 5 decimals
        elif variant == 2:
            lines[k] = f"{stamp} {chan} {frame} T\n"
        else:
            lines[k] = f"(0{stamp[1:]} {chan} {frame}\n"  # a leading zero: 11 digits
    odd = tmp_path / "odd.log"
    odd.write_text("".join(lines), encoding="ascii")
    keep = runtime.pipeline().decoder.reads
    for block_bytes in (1 << 21, 4096):
        assert list(BulkCandumpReader(odd, block_bytes=block_bytes).iter_kept(keep)) == list(
            CanLogReader(odd).iter_kept(keep))
    _assert_same_replay(odd, runtime, block_bytes=4096)


def test_frames_from_any_iterable_decode_in_bulk_as_feed_decodes_them(edge_log, runtime):
    # simulated frames, python-can's formats: chunks of frames decoded by BulkDecoder
    frames = list(CanLogReader(edge_log))
    got, got_counters = _replay(iter(frames), runtime)
    ref, ref_counters = _replay(frames, runtime, bulk_decode=False)
    assert len(got.rows) == len(ref.rows) > 500
    assert [repr(r) for r in got.rows] == [repr(r) for r in ref.rows]
    assert got_counters == ref_counters and got.frames == ref.frames
    assert ref_counters.bad_dlc and ref_counters.wrong_source and ref_counters.error_frames


def test_a_replay_leaves_no_cyclic_garbage_so_it_may_run_with_the_collector_paused(
        edge_log, runtime):
    """``replay_frames`` pauses the automatic collection (``collector_paused``): that is only
    safe while the loop makes no reference cycles, which would then pile up until it ends."""
    import gc

    for bulk_decode, reader in ((True, BulkCandumpReader(edge_log)),
                                (False, CanLogReader(edge_log))):
        gc.collect()
        res, _ = _replay(reader, runtime, bulk_decode=bulk_decode)
        assert gc.isenabled()
        assert len(res.rows) > 500
        del res, reader
        found = gc.collect()  # 0 here; a cycle per tick or frame would be thousands
        assert found < 50, f"{found} objects of cyclic garbage from the replay loop"


def test_a_second_sender_and_a_claim_fight_replay_row_for_row_like_the_streaming_reader(
        bus_lines, runtime, tmp_path):
    # the runs sampled in bulk stop where an address is contested or a frame comes early:
    # a second EEC1 sender for 1 s and another NAME claiming the engine's address
    timed = [(float(s.split(")", 1)[0][1:]), s) for s in bus_lines]
    t0 = timed[0][0]
    for t, s in list(timed):
        if " 0CF00400#" in s and t0 + 2.0 <= t < t0 + 3.0:
            data = s.split("#")[1]
            spoof = data[:4] + ("E0" if data[4:6] != "E0" else "E1") + data[6:]  # its torque
            timed.append((t + 0.004, f"({t + 0.004:.6f}) vcan0 0CF00400#{spoof}"))
    for k in range(6):  # two NAMEs for 0x00, in turn
        t = t0 + 4.0 + 0.2 * k
        timed.append((t, f"({t:.6f}) vcan0 18EEFF00#01020304050607{8 + k % 2:02X}\n"))
    timed.sort(key=lambda x: x[0])
    path = tmp_path / "fight.log"
    path.write_text("".join(s for _, s in timed), encoding="ascii")
    _assert_same_replay(path, runtime)
    _, counters = _replay(BulkCandumpReader(path), runtime)
    assert counters.rate_conflicts >= 1 and counters.name_conflicts >= 1


def test_an_amt_upshift_samples_the_free_engine_in_bulk_as_tick_by_tick(monkeypatch):
    """The shifts' neutrals (ETC1 'shift in process' and 'disengaged') reach the observer's
    free-engine learner the same way from ``batch_sampler`` as from ``Sampler.sample``."""
    import driveline_rt.offline.replay as replay_mod

    runtime = load_runtime(load_service_config(ROOT / "config" / "service_ebc2.toml"))
    scenario = Path(__file__).parent / "files" / "upshifts_1_to_4_ebc2_eec1_off.toml"
    _, _, frames = simulate_cached(scenario)
    log = [f._replace(t_s=LOG_EPOCH_S + f.t_s) for f in frames]
    period = runtime.config.config.loop.period_s
    free_in_bulk = []
    sample_run = replay_mod.sample_run

    def counting(*args):
        out = sample_run(*args)
        free_in_bulk.append(sum(out.clutch_open))
        return out

    monkeypatch.setattr(replay_mod, "sample_run", counting)
    bulk = replay_frames(log, runtime.pipeline(), period)
    ticked = replay_frames(log, runtime.pipeline(), period, bulk_decode=False)
    assert sum(free_in_bulk) > 20  # the neutrals' ticks went through the batch sampler
    assert [repr(r) for r in bulk.rows] == [repr(r) for r in ticked.rows]
    # ... and taught the offset: 46 N m + 2 % of the claimed torque, some 40 N m in a neutral
    assert 25.0 < bulk.rows[-1][12] < 60.0
