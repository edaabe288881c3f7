"""decode → fixed-step sampling → observer: the one pipeline both the service and replay run.

The pipeline never reads a clock or a socket; time is an argument (like opendbc's CANParser).
The live service feeds it the frames it drains from the bus and ticks it at its deadlines;
offline replay feeds it a log's frames and ticks it on the log's own time base. So the two
cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from cantools.database.can import Database

from driveline_rt.can.codec import InputDecoder
from driveline_rt.can.dbc import load_database
from driveline_rt.can.mapping import CompiledMapping, compile_mapping
from driveline_rt.onboard import learned_state
from driveline_rt.onboard.gain_table import GainTable, check_table, load_table
from driveline_rt.onboard.observer import (
    CONSISTENCY_ENGINE_RAD_S,
    DEFAULT_SETTLE_PERIODS,
    HybridObserver,
    StaticEstimator,
    make_estimator,
)
from driveline_rt.onboard.sampler import Sampler
from driveline_rt.params import VehicleParams, load_vehicle
from driveline_rt.service_config import LoadedServiceConfig
from driveline_rt.signals import ObserverInputs, ObserverOutputs

#: A loop behind by more than this many ticks coasts only this far (the cost of catching up must
#: not make it later still); beyond it the estimate lags, and a stale input re-initialises it.
MAX_COAST_TICKS = 20


class EstimationPipeline:
    """Frames in, one ``ObserverOutputs`` per tick out (the same object, updated in place)."""

    def __init__(self, db: Database, compiled: CompiledMapping, table: GainTable,
                 observer: str = "hybrid", *,
                 settle_periods: float = DEFAULT_SETTLE_PERIODS,
                 claim_through_shift: bool | None = None,
                 consistency_engine_rad_s: float = CONSISTENCY_ENGINE_RAD_S) -> None:
        self.table = table
        self.sampler = Sampler.from_mapping(compiled)
        self.decoder = InputDecoder(db, compiled, wheel_radius_m=table.wheel_radius_m,
                                    sampler=self.sampler)
        self.observer: HybridObserver | StaticEstimator = make_estimator(
            observer, table, settle_periods=settle_periods,
            claim_through_shift=(not self.sampler.has_converter if claim_through_shift is None
                                 else claim_through_shift),
            consistency_engine_rad_s=consistency_engine_rad_s)
        self.inputs = ObserverInputs()
        self.outputs = ObserverOutputs()
        self.feed = self.decoder.feed  # bound once: the per-frame call is the hottest path
        self._decoder_tick = self.decoder.tick
        self._sample = self.sampler.sample
        self._step = self.observer.step

    def tick(self, t_s: float) -> ObserverOutputs:
        self._decoder_tick(t_s)
        self._sample(t_s, self.inputs)
        self._step(self.inputs, self.outputs)
        return self.outputs

    def coast(self, n_ticks: int) -> None:
        """Advance the observer over ``n_ticks`` ticks the loop missed (it overran), on the last
        tick's inputs and without a measurement update: the discrete model then stays on the
        bus's time. Without it every missed tick leaves the estimate a period behind a fast
        transient (10 % of the ticks missed: 3.5 % of peak RMS in the gear-4 tip-in, 1.5 % on
        time). Before the next ``tick``, which then has the new measurements."""
        inp = self.inputs
        e_new, w_new = inp.engine_speed_new, inp.wheel_speed_new
        inp.engine_speed_new = inp.wheel_speed_new = False
        step, out = self._step, self.outputs
        for _ in range(min(n_ticks, MAX_COAST_TICKS)):
            step(inp, out)
        inp.engine_speed_new, inp.wheel_speed_new = e_new, w_new
        if isinstance(self.observer, HybridObserver):
            self.observer.discard_stay()

    def can_filters(self) -> list[dict]:
        return self.decoder.can_filters()

    def restore_learned(self, path: Path, vehicle_hash: str) -> bool:
        """Start the observer from the state file's learned values (if they are this
        vehicle file's); True if something was restored."""
        if not isinstance(self.observer, HybridObserver):
            return False
        learned = learned_state.load_learned(path, vehicle_hash)
        if learned is None:
            return False
        self.observer.restore(learned)
        return True

    def learned(self) -> dict | None:
        """What the observer learned (None for the baselines, which learn nothing)."""
        return self.observer.learned() if isinstance(self.observer, HybridObserver) else None

    def save_learned(self, path: Path, vehicle_hash: str) -> bool:
        learned = self.learned()
        return learned is not None and learned_state.save_learned(path, vehicle_hash, learned)


@dataclass
class LoadedRuntime:
    """Everything the service or a replay loads at start-up, validated against each other."""

    config: LoadedServiceConfig
    db: Database
    vehicle: VehicleParams
    table: GainTable
    mapping: CompiledMapping

    @property
    def state_path(self) -> Path | None:
        """Where the learned values are kept (``files.state``, else ``$STATE_DIRECTORY``)."""
        return learned_state.default_state_path(self.config.config.files.state,
                                                Path(self.config.source))

    def pipeline(self, observer: str | None = None) -> EstimationPipeline:
        loop = self.config.config.loop
        return EstimationPipeline(self.db, self.mapping, self.table, observer or loop.observer,
                                  settle_periods=loop.settle_periods,
                                  claim_through_shift=loop.claim_through_shift,
                                  consistency_engine_rad_s=loop.consistency_engine_rad_s)


def load_runtime(cfg: LoadedServiceConfig, *, gain_table: Path | None = None,
                 vehicle: Path | None = None, dbc: Path | None = None) -> LoadedRuntime:
    """Load the DBC, vehicle file and gain table a service config names and check that they
    belong together (hash, period, gear count, mapped signals); ConfigError otherwise."""
    dbc_path = dbc or cfg.dbc_path
    vehicle_path = vehicle or cfg.vehicle_path
    table_path = gain_table or cfg.gain_table_path
    db = load_database(dbc_path)
    params = load_vehicle(vehicle_path)
    table = load_table(table_path)
    check_table(table, params, cfg.config.loop.period_s, table_source=str(table_path),
                vehicle_source=str(vehicle_path))
    mapping = compile_mapping(cfg.config.inputs, db, wheel_radius_m=params.vehicle.wheel_radius_m,
                              config_path=str(cfg.source), dbc_path=str(dbc_path))
    return LoadedRuntime(cfg, db, params, table, mapping)
