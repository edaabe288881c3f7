"""The constant-gain hybrid observer of Sections 3–3.1 (Eqs. 3, 7, 10–13), and two baselines.

A step reads one ``ObserverInputs`` and writes one ``ObserverOutputs`` in place; it never reads a
clock or a socket. All matrices come precomputed from the gain table and are unpacked here into
flat tuples of Python floats once, because a 6-state step in scalar arithmetic costs a few
microseconds while the equivalent small-array numpy calls cost tens.

Per tick, in filter form (see ``design.gains``):

1. select the mode by Eq. (7) on the prior estimate (ERRATA reading): at ``θ_b = −α`` contact
   while ``h(x) < 0``; at ``θ_b = +α`` contact while ``h(x) > 0``; inside the backlash always
   backlash mode;
2. correct with that mode's gain for the measurements that are new this tick, the innovation
   taken against ``C x + D u`` of the table (the wheel sensor is on the rim, inside the
   compliance; the engine speed is on average half a tick old; offline/design/table.py)
   (the gains of the
   unobservable states are zero: θ_b is held in contact; Δθ and θ_b are not corrected in
   backlash, where the prediction propagates them by Eqs. (12)–(13));
3. publish the shaft torque of Eq. (3), ``k (Δθ − θ_b) + c (θ̇_m/i − θ̇_w − θ̇_b)``, which is
   ``c·h(x)`` in contact (``θ̇_b = 0``) and exactly zero in backlash (``θ̇_b = h(x)``); the
   hybrid adds in contact a share of what the engine-speed innovation says the model misses
   (``ENGINE_SIDE_*``), and withholds a tick the engine speed does not fit
   (``CONSISTENCY_*``) or one just before the model's own stop (``APPROACH_TICKS``);
4. predict with the mode's exact-ZOH model, keeping ``θ_b`` within ``[−α, α]``.

After a decoupled phase (a shift) the start is a guess: the model starts on the stop of the
torque's sign, but the truth may still have its gap to cross. For the settling time a second
model starts in the middle of the gap, and the one whose engine speeds fit better goes on
(``GAP_HYPOTHESIS``). While an AMT synchronises the engine turns free of the driveline, and
its balance measures EEC1's torque error (offset and scale, ``FREE_*``).
"""

from __future__ import annotations

import copy
import math
import statistics
from collections import deque
from typing import NamedTuple

from driveline_rt.onboard.gain_table import GainTable, GearTable, two_mass_frequency_hz
from driveline_rt.signals import Mode, ObserverInputs, ObserverOutputs

_isfinite = math.isfinite
_CONTACT, _BACKLASH = int(Mode.CONTACT), int(Mode.BACKLASH)
_DECOUPLED, _INVALID = int(Mode.DECOUPLED), int(Mode.INVALID)

_SUBSETS = ("both", "engine", "wheel")

#: Periods of the first driveline mode the observer runs after a gear engages before it claims
#: a torque (``HybridObserver``; ``loop.settle_periods`` of the service config).
DEFAULT_SETTLE_PERIODS = 0.0

#: Time constant of the speed-ratio error estimate (s of steady contact).
RATIO_TIME_S = 2.0
#: Bound of the speed-ratio error estimate (a tyre is not 5 % off).
RATIO_ERROR_MAX = 0.05
#: Ticks of uninterrupted contact before the ratio is learned (the twist of a re-contact settles).
RATIO_CONTACT_TICKS = 50
#: Minimum wheel speed (rad/s) for learning the ratio: the mismatch is relative to it.
RATIO_MIN_WHEEL_RAD_S = 3.0
#: The ratio is learned while the engine torque is within this share of its mean over the
#: last RATIO_STEADY_TIME_S.
RATIO_STEADY_SHARE = 0.1
RATIO_STEADY_TIME_S = 0.5
#: ... and while the estimated twist rate is below this share of the wheel speed.
RATIO_RINGING_SHARE = 0.02
#: Minimum shaft torque estimate, as engine torque (N m) times the gear's ratio, for learning the
#: ratio: near zero torque the truth may rattle through its backlash while the model holds
#: contact, and its mismatch there is no ratio error (an engine torque gate let a gear-2 case
#: whose losses ate most of its 370 N m learn +0.4 % from it, and its torque estimate went
#: 1.3 kN m high).
RATIO_MIN_ENGINE_TORQUE_NM = 200.0
#: Longest time, in ticks, one wheel-speed update stands for in the ratio estimate.
RATIO_MAX_GAP_TICKS = 20
#: Share of a re-contact's measured contact-point error taken into the backlash estimate.
BACKLASH_LEARN_RATE = 0.5
#: The backlash estimate stays within these multiples of the vehicle file's.
BACKLASH_BOUNDS = (0.3, 3.0)
#: A torque is published only where the model explains the engine speed: on a tick whose new
#: engine speed misses the model's prediction by more than this (rad/s) *and* by more than
#: ``CONSISTENCY_K`` times the running RMS of the innovations (``CONSISTENCY_TIME_S``) the
#: output is not valid (counted in ``inconsistent``). Such a tick is the model in the gap
#: while the truth already pushes, a clunk of the wrong size, the first swing after a shift:
#: where the largest errors are. The relative bound keeps a truck whose engine speed rings
#: with its own noise (the recorded truck: 4 Hz at 1-2 rad/s) from losing its estimate:
#: there it costs 3 % of the valid ticks and moves neither the slope band nor the steady
#: torque. 391 cases of seeds 2026, 7, 4242, 31337: p50 / p95 4.07 / 13.04 -> 3.34 / 11.07,
#: coverage p05 0.982 -> 0.960 (0.5 rad/s: 0.952; 0.7: 3.42, 0.964; benchmarks/accuracy.md).
#: Hybrid only: the linear baseline stays the paper's (with this check its gap errors would
#: be hidden as well: its coverage p05 0.982 -> 0.919).
CONSISTENCY_ENGINE_RAD_S = 0.6
CONSISTENCY_K = 4.0
CONSISTENCY_TIME_S = 2.0
_CONSISTENCY_K2 = CONSISTENCY_K * CONSISTENCY_K
#: Nor is a torque published on a tick in backlash mode whose model would reach its stop
#: within this many ticks at the relative speed of Eq. (7): there a truck whose gap is
#: smaller than the model's (a model late to its stop) already pushes, and a zero published
#: then is off by the whole first rise of the clunk (seed 2026 case_0186, EBC2: 2.4 and
#: 4.6 kN m on the two ticks before the model's contact). Where the model is on time that
#: tick is in the truth's gap too and costs no coverage; where it is late it costs what it
#: hides. Seeds 2026 / 555, p50, backlash_ratio_p90, coverage p05: 3.19 / 3.17, 0.71 / 0.73,
#: 0.964 / 0.962 with none; 3.10 / 3.14, 0.69 / 0.68, 0.959 / 0.957 with 1 tick; 3.06 /
#: 3.12, 0.64 / 0.66, 0.955 / 0.951 with 2, too near the coverage target of 0.95
#: (benchmarks/accuracy.md). 0 turns it off.
APPROACH_TICKS = 1.0
#: In contact the published torque is the model's plus this share of what the engine side's
#: balance says the model misses. A lasting engine-speed innovation r means the model's shaft
#: torque disagrees with i (u - b w_e - J dw_e/dt): the filter's steady correction K r
#: balances a drift B du, so du = K r / B (contact mode's gains, ``_GearCoeffs.es_gain``) is
#: that disagreement as an engine torque. The designed gains correct the twist from it only
#: slowly (its process noise is small: a stiff shaft), so on a truck whose stiffness, mass
#: or gap is not the file's the twist lags the engine (seed 2026: the tick's torque error
#: correlates -0.51 with i du, low-passed). Output only: the filter, its learners and checks
#: run on the model's torque. Hybrid only: the linear baseline stays the paper's filter. Seed
#: 2026's 200 cases (chosen there: shares 0.5-1.8, 10-100 ms): p50 / p90 / p95 3.10 / 8.20 /
#: 10.51 -> 2.84 / 6.47 / 9.52, backlash_ratio_p90 0.69 -> 0.59; seeds 7 and 555 likewise
#: (benchmarks/accuracy.md, "Session 18"); of 600 cases 73 better by more than a point, none
#: worse. 0 turns it off.
ENGINE_SIDE_SHARE = 0.75
#: ... the innovation low-passed over this time first (engine speeds at 10 ms are noisy) ...
ENGINE_SIDE_TIME_S = 0.028
#: ... and the share scaled down by (this x the design's engine-speed noise)^2 / the running
#: mean square of the innovations (CONSISTENCY_TIME_S) where that is larger. The evidence is
#: the model's small misses; a truck whose engine speed the model does not explain at all is
#: no such evidence. The recorded truck's innovations are 0.85 rad/s RMS (its 4 Hz ringing),
#: the simulated truck's 0.03-0.14: unscaled, the share turned its steady gear-4 push from
#: 0.61 to 0.37 x u i and its first estimates after a shift into pulls of -0.9 u i.
ENGINE_SIDE_NOISE_FACTOR = 1.5
#: A backlash stay's mean engine torque error (claimed − true at its mean claimed torque) is
#: one row of the (β, s, δ) filter of the free-engine phases (FREE_*), of this noise (N m):
#: STAY_R_NM, and STAY_R_TICKS_NM / n for a stay of n counted ticks. Its first ticks still
#: carry the switch's transient and its ends the truth's own, a few ticks off the model's:
#: against the truth's ε, stays the truth spent in its gap scatter by 45, 17, 10 and 4 N m
#: at 1-10, 10-25, 25-60 and more ticks (four seeds, 1661 stays). Before, each stay moved β
#: by a fixed share, n ticks / 0.25 s, whatever the filter already knew: a first stay in
#: gear 8 and the tenth the same, and the scale never (benchmarks/accuracy.md, "Session 20").
STAY_R_NM = 20.0
STAY_R_TICKS_NM = 500.0
#: ... times this in a gear whose half period of the first mode holds fewer than three
#: wheel speeds (EBC2 from gear 6 up): such a stay's mean is less clean, but never learning
#: there left the offset of half the campaign's cases unseen
STAY_UNRESOLVED_FACTOR = 2.0
#: ... and times this for a stay that came back to the stop it left without going further from
#: it than this share of the half gap: a truth near zero torque on its stop and a model that
#: dipped into its gap with the twist's noise look alike, and such a stay's mean is the shaft
#: torque (braking_coasting, EBC2: the truth at -240 N m throughout, the model 3 % of its gap
#: in for 0.4 s, the stay's mean -38 N m against an EEC1 error of 0; 3.6 % of peak at the full
#: noise, 2.2 with it)
STAY_SHALLOW = 0.1
STAY_SHALLOW_FACTOR = 3.0
#: However many measurements came before, the filter never knows the error at a measurement's
#: torque better than this (N m; its offset variance is raised to it): with no process noise
#: a truck that has driven an hour would have stopped learning, and EEC1's error moves with
#: the engine's temperature and the fuel
FREE_P_BIAS_MIN_NM = 10.0
#: Ticks in backlash mode before the offset is learned (the switch's own transient first).
BIAS_MIN_BACKLASH_TICKS = 5
#: Periods of the first mode after a (re)start before the offset is learned.
BIAS_WAIT_PERIODS = 0.5
#: A backlash stay whose mean offset error is beyond this is not a measurement of the offset
#: (N m): a model that left one stop while the truth stayed on the other (a tip-in from a
#: twist estimate on the wrong side) sees the shaft torque in its engine innovation.
BIAS_STAY_MAX_NM = 100.0
#: Ticks at the end of a backlash stay left out of the offset estimate: the model declares
#: contact a little after the truth, whose torque is in the stay's last innovations.
BIAS_END_TICKS = 5
#: Bound of the offset estimate (N m at the engine; EEC1 is a few per cent of 2-3 kN m off).
BIAS_MAX_NM = 200.0
#: In backlash mode the engine innovation, as an engine torque error (``bias_gain``), is the
#: EEC1 offset left over, a few tens of N m; beyond this (N m, low-passed over STUCK_TIME_S)
#: it is a shaft torque the model does not have: the truth is in contact on a stop while the
#: model sits in its gap, and the model is put on that stop.
STUCK_ENGINE_NM = 100.0
STUCK_TIME_S = 0.1
#: ... each tick's error clipped to this (N m): it takes some ten ticks of one to decide
STUCK_CLIP_NM = 2.0 * STUCK_ENGINE_NM
#: ... while the engine torque changes slower than this (N m/s): in a tip-in the engine
#: innovation carries the torque signal's timing (a 6 kN m/s step, 20 ms late, is 120 N m)
STUCK_STEADY_NM_S = 3000.0
#: ... after this many ticks of the stay (a clunk's rebounds are shorter, and ring)
STUCK_MIN_TICKS = 20
#: ... unless the model's own relative speed takes it to that stop within this many ticks.
STUCK_ARRIVE_TICKS = 10
#: A model late to the stop it is travelling to (the truth's gap smaller than the file's, or
#: the gap entered further on than the model placed it): the truth's impact shows in the
#: engine innovation as an engine torque error of the direction of travel, a step on what the
#: stay showed before (the unlearned offset). IMPACT_SAMPLES engine speeds in a row beyond
#: IMPACT_ENGINE_NM of that step put the model on the stop; the stuck check would wait
#: STUCK_ARRIVE_TICKS for a model already on its way. 2 samples took the jolt of the truth
#: leaving the other stop for an impact (seed 2026: 16 cases worse by > 0.5 point).
IMPACT_ENGINE_NM = 40.0
IMPACT_SAMPLES = 3
#: ... after this many ticks of the stay (the step is taken against the stay's mean so far)
IMPACT_MIN_TICKS = 10
#: A model early at its stop (the truth's gap wider than the model's): the model loads the
#: engine with its torque, the truth's engine runs on free, and the engine innovation as an
#: engine torque error is, against the stay's mean, the model's torque · 1/i the wrong way.
#: EARLY_SAMPLES engine speeds in a row, within EARLY_WINDOW_TICKS of the contact, beyond
#: EARLY_SHARE of that torque (and EARLY_MIN_NM) put the model back into its gap, which is
#: then at least as wide as the relative angle it has travelled, and EARLY_MARGIN wider.
#: EARLY_SHARE 0.8, not 0.5: a firing widens the model's gap for the rest of the drive, and at
#: half the torque the check also fired on re-contacts that were on time (a clunk's rebound,
#: the gearbox side swung by the clutch damper), so the gap ran wide and the next re-contacts
#: came late (six seeds' backlash_ratio_p90 0.61-0.68 -> 0.55-0.66, benchmarks/accuracy.md).
EARLY_SAMPLES = 3
EARLY_WINDOW_TICKS = 12
EARLY_SHARE = 0.8
EARLY_MIN_NM = 60.0
EARLY_MARGIN = 0.15
#: ... by at most this share of the vehicle file's backlash per firing: past the truth's stop
#: the relative angle is twist again, and a clunk's rebound looks free as well
EARLY_STEP = 0.5
#: ... after a stay of this many ticks (the rebounds of a clunk are not crossings)
EARLY_MIN_STAY_TICKS = 10
#: ... if the stay's mean engine torque error was within BIAS_STAY_MAX_NM (a model in its gap
#: while the truth pulled on a stop has the shaft torque there: the twin started in the middle
#: of the gap after a shift); at most this many times in one stay (a model that misfits the
#: contact itself would go on)
EARLY_MAX_PER_STAY = 2
#: After a decoupled phase, run beside the model on its stop one in the middle of the gap, with
#: no twist, for the settling time (outputs are invalid then), and keep the one with the smaller
#: sum of squared engine-speed innovations. Starting on the stop, a truth with a wide gap still
#: to cross gets a twist of 6-11 kN m wound up by the transient gains (seed 2026, shift cases
#: without the EEC1 errors: p90 16.0 -> 13.5, 12 cases better and 1 worse; from the far stop
#: instead the narrow gaps got a clunk the truth never had: 3 worse by up to 1.5 points).
GAP_HYPOTHESIS = True
#: The slope the observer starts from when it knows none (at start, after ``reset``) is the
#: wheel-side balance of that moment, with the wheel acceleration over the last window of
#: this length (s): starting from a level road, the slope took 3 filter time constants to
#: converge (3 × 3.2 s on the recorded truck, whose slope ran from 0 to −5 % grade meanwhile).
SLOPE_START_WINDOW_S = 0.5
#: ... within the range DRV_EST1 can carry (±0.32 rad)
SLOPE_START_MAX_RAD = 0.3
#: While an AMT synchronises (``clutch_open``) the engine turns free of the driveline:
#: J ω̇ = true torque − b ω with the table's engine alone, so what the claimed torque has beyond
#: that is EEC1's error there. It is measured over chunks of this length (s), ...
FREE_CHUNK_S = 0.05
#: ... and each chunk is one row of the measurement, claimed − (J ω̇ + b ω) = β + s · claimed
#: + δ · J ω̇ (below). Chunks whose error is beyond this (N m) of the phase's median error,
#: plus FREE_SPREAD times their J ω̇'s distance from its median, are left out: the clutch
#: gripping again (the closing, still 'shift in process' and 'disengaged') adds its torque,
#: some hundreds of N m within 50 ms, and an idle governor catching the engine a spike of as
#: much (seed 4242 case_0031: −283 N m among chunks of 48-118).
FREE_AGREE_NM = 30.0
#: ... what an engine inertia off by up to this share (3 σ of FREE_P_INERTIA) makes chunks
#: disagree by. In a downshift's rev-up J ω̇ runs from 0 to 1.8 kN m within the phase, so an
#: inertia 10 % off spreads the chunks by 100-200 N m: before, only the longest run of
#: chunks agreeing within FREE_AGREE_NM was taken (one measurement at its mean torque), and a
#: rev-up's chunks never agreed (seed 4242 case_0093: errors 9, −90, −36, 29 N m at J ω̇ 0.25-
#: 1.7 kN m, nothing learned, 70 % of peak off; 22.9 now).
FREE_SPREAD = 0.3
#: ... of at least this many chunks.
FREE_MIN_CHUNKS = 2
#: The error is taken as an offset and a scale, claimed − true = β + s · claimed (J1939's
#: percent torque is a model's, off in both), measured at a phase's torques: an upshift's
#: near −250 N m, a downshift's rev-up up to full torque. A Kalman filter on (β, s) (and δ,
#: below) splits each phase between them, from these prior standard deviations (N m, -)
#: and this measurement noise (N m; chunks scatter by 5-15 N m in the shipped 1 -> 6
#: upshift), plus FREE_JITTER of the chunk's J ω̇ (its engine speeds' timestamps jitter by
#: some 0.3 ms: 1-2 % of a 50 ms chunk's slope). Each of a phase's n chunks counts with √n
#: times that noise, so a phase weighs as one measurement however long it is, and its
#: chunks' spread of J ω̇ is what tells δ apart: every chunk at full weight let a 2-3 s
#: neutral in a coast, whose clutch stays closed (the gearbox input turns with the engine,
#: beyond the table's engine), teach offsets of the wrong sign (seed 2026: 6 coast cases
#: 1.4-13.9 points worse). Against one measurement per phase (the longest agreeing run):
#: seeds 2026, 7, 4242, 31337 p50 / p90 / p95 2.84 / 6.47 / 9.52, 2.93 / 5.96 / 8.80, 2.68 /
#: 7.27 / 13.89, 3.01 / 6.89 / 8.13 -> 2.80 / 6.06 / 9.02, 2.92 / 5.96 / 8.27, 2.69 / 7.16 /
#: 13.87, 2.97 / 5.91 / 8.01, 26 cases better by more than a point, 5 worse; seeds 555 and
#: 9001 (not used to choose): 9.03 -> 9.04, 9.59 -> 8.70, 8 better, none worse
#: (benchmarks/accuracy.md, "Session 19"). The split against learning only an offset, from
#: runs below 600 N m (seeds 2026, 7, 4242, 31337, sum of the 800 hybrid RMS changes in
#: points of peak): -120 with it, -89 with a run's error all taken as offset, -49 with a
#: rev-up's all taken as scale.
FREE_P_BIAS_NM = 69.0
FREE_P_SCALE = 0.03
FREE_R_NM = 15.0
FREE_JITTER = 0.02

#: The engine's inertia is the vehicle file's, and a truck's is not: a flywheel variant, a fan
#: whose viscous clutch is in. Its error δ shows in a free phase as δ · J ω̇ (some −600 N m in
#: an upshift: 10 % is 60 N m), which taken as EEC1's error would be applied in contact, where
#: J ω̇ is not there. So the filter carries δ as a third state, of this prior standard
#: deviation (relative), and a run's J ω̇ is its third regressor: an upshift (J ω̇ < 0 at low
#: torque) and a rev-up (> 0 at high torque) tell it apart from the offset and the scale.
#: Upshifts alone do not: each is then shared between δ and β by their priors. Chosen on the
#: shift and coast cases of seeds 2026, 7 and 4242 with the truth's engine inertia drawn
#: 0.9-1.1× (190 cases, sum of hybrid RMS changes against the (β, s) filter, points of peak):
#: 0.1 −43, 0.15 −42, 0.2 −47 (but +1 on seed 31337, where 0.1 is −8), 0.058 (the draw's
#: own deviation) −12 on seed 2026 alone, no learning from the free engine at all −30. Where
#: the truth's inertia is the file's (seed 2026's 69) it gives back 7 of the 45 points the
#: (β, s) filter won there.
FREE_P_INERTIA = 0.1
#: A gain table designed from a file whose J ``calibrate`` identified says how well it is known
#: (``engine_inertia_rel_sd``); the prior is that, but never below this: the fan clutch, a
#: J identified on another day. With the prior at 0.1 the calibration benchmark's upshift, on a
#: calibrated file, gave 5.15 % of peak (target 5); at 0, 0.03, 0.05: 4.76, 4.80, 4.89.
FREE_P_INERTIA_CALIBRATED = 0.02
#: The scale estimate stays within this.
SCALE_MAX = 0.05
#: A restart keeps the (β, s, δ) filter's covariance with its values, plus this much more
#: doubt, 1 σ each: a restart that forgot it started each drive from the prior around the
#: kept values, so every drive's few rows moved them with a prior's weight and they never
#: settled. Seed 2026's warm cases (benchmarks/campaign_warm.py; accuracy.md, "Session 21")
#: after 3 and after 12 earlier drives, p50 / p90 / p95 / max: forgetting it 2.18 / 3.85 /
#: 5.15 / 8.9 and 2.36 / 4.29 / 5.38 / 27.7; keeping it with 20 N m, 0.5 %, 1 % more 2.10 /
#: 3.79 / 4.92 / 17.4 and 2.22 / 3.92 / 4.98 / 26.8 (the earlier drives' confident offset
#: kept a gear-1 truck wrong); with these (and no firing moving the kept backlash) 2.08 /
#: 3.76 / 5.14 / 9.3 and 2.25 / 4.01 / 5.11 / 7.1. Never above the prior.
RESTART_Q_BIAS_NM = 50.0
RESTART_Q_SCALE = 0.015
RESTART_Q_INERTIA = 0.01
#: The engine inertia's relative error a restart takes up stays within this (3 σ of the
#: uncalibrated prior).
INERTIA_ERROR_MAX = 3.0 * FREE_P_INERTIA


class _Chunk(NamedTuple):
    """One 50 ms chunk of a free-engine phase, as its means."""

    error_nm: float  # claimed − (J ω̇ + b ω)
    torque_nm: float  # claimed
    inertia_nm: float  # J ω̇ with the table's J


def _chunks_an_inertia_error_explains(chunks: list[_Chunk]) -> list[_Chunk]:
    """The chunks whose error is within FREE_AGREE_NM + FREE_SPREAD |J ω̇ − its median| of the
    median error: what an engine inertia off by up to FREE_SPREAD can make them disagree by."""
    if not chunks:
        return []
    e_mid = statistics.median(c.error_nm for c in chunks)
    a_mid = statistics.median(c.inertia_nm for c in chunks)
    return [c for c in chunks
            if abs(c.error_nm - e_mid) <= FREE_AGREE_NM + FREE_SPREAD * abs(c.inertia_nm - a_mid)]


class _ModeCoeffs:
    """One gear × mode of the table as flat float tuples (row-major)."""

    __slots__ = ("Ad", "Bd", "C", "D", "gains")

    def __init__(self, mode_table, n_states: int = 6) -> None:
        self.Ad = tuple(float(v) for row in mode_table.Ad for v in row)
        self.Bd = tuple(float(v) for row in mode_table.Bd for v in row)
        # predicted measurements y = C x + D u: the rim speed (two_mass.c_measured), taken
        # half a tick before the tick on average (offline/design/table.py, delayed_output)
        self.C = tuple(float(v) for row in mode_table.C for v in row)
        self.D = tuple(float(v) for row in mode_table.D for v in row)
        self.gains = tuple(
            tuple(float(v) for row in mode_table.gains[s] for v in row) for s in _SUBSETS
        )
        # The step computes the slope rows of the prediction from the slope block alone; that
        # is the model's structure (nothing but the slope drives δ and v_δ), and a table that
        # says otherwise is not one this observer can run.
        ad, bd = self.Ad, self.Bd
        if any(ad[r * n_states + k] != 0.0 for r in (4, 5) for k in range(4)) or any(
                bd[r * 2 + k] != 0.0 for r in (4, 5) for k in range(2)):
            raise ValueError("gain table: the slope states are driven by other states or "
                             "inputs; this observer needs them to be a random walk")


class _GearCoeffs:
    __slots__ = (
        "alpha",
        "alpha_pre",
        "backlash",
        "bias_gain",
        "bias_wait",
        "c",
        "contact",
        "es_gain",
        "gear",
        "i_total",
        "k",
        "kc",
        "learn_resolved",
        "learn_ticks",
        "n_transient",
        "ratio",
        "ratio_tol",
        "ratio_wait",
        "rim_rate",
        "settle_coupled_ticks",
        "settle_ticks",
        "transient",
    )

    def __init__(self, g: GearTable, period_s: float, settle_periods: float,
                 ratio_tolerance: float, wheel_speed_period_s: float,
                 engine_side_step: float) -> None:
        p = g.two_mass
        self.gear = g.gear
        self.ratio = g.ratio
        self.ratio_tol = ratio_tolerance * g.ratio
        self.i_total = p.i_total
        self.k = p.k_drivel
        self.c = p.c_drivel
        self.kc = p.k_drivel / p.c_drivel
        self.alpha = p.alpha
        # α = the lumped backlash (learned online) + the clutch pre-stage zone (fixed)
        self.alpha_pre = p.alpha - p.backlash_half_rad
        self.contact = _ModeCoeffs(g.contact)
        self.backlash = _ModeCoeffs(g.backlash)
        # In backlash mode no torque crosses the driveline, so a lasting engine-speed
        # innovation is an error of the engine torque signal: the filter's correction K r
        # balances the prediction's drift B (u - true), hence offset error = -K r / B
        b_u = self.backlash.Bd[0]
        k_e = self.backlash.gains[1][0]
        self.bias_gain = k_e / b_u if b_u > 0.0 else 0.0
        # the same balance in contact mode: the engine side's share (ENGINE_SIDE_*) moves by
        # this times each engine innovation (engine_side_step: share x low-pass step)
        b_c = self.contact.Bd[0]
        self.es_gain = (-engine_side_step * self.contact.gains[1][0] / b_c if b_c > 0.0
                        else 0.0)
        self.transient = tuple(
            tuple(tuple(float(v) for row in step[s] for v in row) for s in _SUBSETS)
            for step in g.contact.transient)
        self.n_transient = len(self.transient)
        period_ticks = 1.0 / (first_mode_hz(g) * period_s)
        self.settle_ticks = max(round(settle_periods * period_ticks), len(self.transient))
        # ``settle_periods`` counts again from the end of a shift (ETC1 'shift in process'
        # cleared): an automatic engages long before that, its driveline ringing from the shift
        self.settle_coupled_ticks = round(settle_periods * period_ticks)
        # after a re-contact, the twist corrections of half a period of the first mode (and
        # at least 0.3 s) measure how far off the contact point was
        self.learn_ticks = max(round(0.5 * period_ticks), round(0.3 / period_s))
        # ... if that half period holds three wheel speeds or more: with fewer (the recorded
        # truck's 100 ms EBC2 against its 4-5 Hz first mode) the estimate's ringing after a
        # shift passes for reversals, and the backlash estimate ran to its bound
        self.learn_resolved = 0.5 * period_ticks * period_s >= 3.0 * wheel_speed_period_s
        # the ratio is learned from one period of the first mode after the engine torque
        # settled: a mean begun in the ringing of a torque step is biased by its first swing
        self.ratio_wait = round(period_ticks)
        # ... from BIAS_WAIT_PERIODS of the first mode after a (re)start: an engagement's jolt
        # is torque through a driveline the model may already place in its backlash
        self.bias_wait = len(self.transient) + round(BIAS_WAIT_PERIODS * period_ticks)
        # a torque change per tick as the rate it twists the driveline between engine and rim
        # (the sensor's share 1 − β of the twist, two_mass.c_measured)
        self.rim_rate = (1.0 - p.rim_share) / (p.k_drivel * period_s)


def _restarted_cov(kept: object, prior: tuple[float, ...]) -> list[float] | None:
    """The (β, s, δ) covariance a restart starts from: the kept one (upper triangle by rows,
    as ``_fe_p``) plus the ``RESTART_Q_*`` doubt, each state's variance at most the prior's
    (scaled as D P D, so it stays a covariance); None if ``kept`` is no such matrix."""
    if not (isinstance(kept, list) and len(kept) == 6
            and all(isinstance(v, (int, float)) and _isfinite(v) for v in kept)):
        return None
    bb, bs, bd, ss, sd, dd = (float(v) for v in kept)
    bb += RESTART_Q_BIAS_NM ** 2
    ss += RESTART_Q_SCALE ** 2
    dd += RESTART_Q_INERTIA ** 2
    # positive definite (Sylvester): the leading minors of [[bb bs bd] [bs ss sd] [bd sd dd]]
    m2 = bb * ss - bs * bs
    m3 = bb * (ss * dd - sd * sd) - bs * (bs * dd - sd * bd) + bd * (bs * sd - ss * bd)
    if not (bb > 0.0 and m2 > 0.0 and m3 > 0.0):
        return None
    f = [min(1.0, math.sqrt(prior[i] / v)) for i, v in ((0, bb), (3, ss), (5, dd))]
    return [bb * f[0] * f[0], bs * f[0] * f[1], bd * f[0] * f[2],
            ss * f[1] * f[1], sd * f[1] * f[2], dd * f[2] * f[2]]


def first_mode_hz(g: GearTable) -> float:
    """The gear's first driveline mode: the two-mass model's, both inertias on the wheel side."""
    p = g.two_mass
    return two_mass_frequency_hz(p.j_engine_side * p.i_total**2, p.j_wheel_side, p.k_drivel)


class HybridObserver:
    """Switching contact/backlash constant-gain Kalman observer.

    Parameters
    ----------
    table:
        The offline design (one ``GainTable``).
    hybrid:
        ``False`` gives the *linear* baseline: a constant-gain Kalman filter of the contact model
        only, with no backlash (``θ_b`` held at 0), as a user would build without the paper.
    ratio_tolerance:
        Relative mismatch between the reported gear ratio and the table's ratio beyond which
        the driveline is taken as not coupled.
    speed_ratio_tolerance, speed_ratio_time_s, min_wheel_speed_rad_s:
        The measured speed ratio must match the gear too: the slip ``ω_e/(i_tr i_D) − ω_w``,
        low-passed with ``speed_ratio_time_s`` (the driveline twists: in gear 1 at 5 km/h the
        first mode alone swings the instantaneous slip by ±60 % of the wheel speed), must stay
        within ``speed_ratio_tolerance · ω_w``; below ``min_wheel_speed_rad_s`` the ratio is
        not judged and the driveline is taken as not coupled. A wrong gear is ≥ 25 % off.
    divergence_engine_rad_s, divergence_wheel_rad_s, divergence_ticks:
        A measurement whose innovation is beyond its bound is not used (counted in
        ``outliers``); outliers on that many consecutive ticks reset the estimate from the
        measured speeds (counted in ``outputs.resets``).
    settle_periods:
        After each (re-)initialisation the filter runs this many periods of the gear's first
        driveline mode (0.8 Hz in gear 1 to 6.5 Hz in gear 12 for the default truck) before its
        torque is claimed valid. It starts from the quasi-static torque ``u·i``, but a gear
        re-engages with that mode ringing: the true torque is then up to ±70 % of peak away
        from ``u·i``, and the filter needs about one period of the mode to lock on (measured on
        the 1→6 upshift: 72 % of peak worst error with no settling, 7 % after one period).
        Meanwhile the mode is published, the torque is not (``valid`` false).
    claim_through_shift:
        An AMT sets ETC1's 'shift in process' as it begins to ramp the engine torque down,
        with the clutch still closed: the driveline the model has been tracking still carries
        that torque. With this set, the torque stays claimed until the driveline opens, if
        the model has seen the driveline coupled since its last (re-)initialisation; the ramp
        back up after the clutch closed is still not claimed (seed 2026's and 4242's shift
        cases: claiming it made 10 and 7 cases worse by more than half a point, benchmarks/
        accuracy.md). Not for a driveline with a torque converter, whose power shifts hand
        the torque from clutch to clutch while ETC1 still reports the old gear engaged.
    consistency_engine_rad_s:
        A tick whose new engine speed misses the model's prediction by more than this and by
        more than ``CONSISTENCY_K`` times the running RMS of the innovations publishes no
        torque (``inconsistent`` counts them). Hybrid only; 0 turns it off.
    """

    # slots: the step reads some twenty attributes a tick, and slot reads are the cheapest
    __slots__ = ("_acc_n", "_acc_w", "_acc_w0", "_acc_window", "_after_decoupled", "_approach_s",
                 "_beta", "_bias_last", "_bias_n", "_bias_sum", "_bias_u", "_bias_void", "_bias_w",
                 "_bl", "_bl_file", "_bl_kept", "_bl_max", "_bl_min", "_bl_run", "_claim_shift",
                 "_cons2", "_cons_a", "_cons_ms", "_contact_run", "_div_count", "_div_e",
                 "_div_ticks", "_div_w", "_drag", "_e_delay_ticks", "_early_leave", "_early_n",
                 "_early_ref", "_early_run", "_early_sgn", "_early_stay", "_early_win", "_early_x2",
                 "_eps", "_eps_a", "_eps_gear", "_eps_n", "_eps_saved", "_es_f", "_es_keep",
                 "_es_ref2", "_fe_b", "_fe_chunk_ticks", "_fe_chunks", "_fe_dj", "_fe_int", "_fe_j",
                 "_fe_n", "_fe_on", "_fe_p", "_fe_p0", "_fe_sums", "_fe_u", "_fe_v", "_fe_w0",
                 "_gears", "_imp_n", "_imp_run", "_imp_sum", "_inv_ratio", "_last_torque",
                 "_learn_sign", "_learn_sum", "_learn_win", "_leave_sign", "_min_ww", "_n_gears",
                 "_need_init", "_r2", "_reengaging", "_res_prev", "_roll", "_scale", "_settle",
                 "_slip_a", "_slip_f", "_slip_gear", "_slope_known", "_speed_ratio_tol",
                 "_stay_depth", "_steady_run", "_stuck_a", "_stuck_du", "_stuck_f", "_torque_at_w",
                 "_tr", "_twin", "_twin_out", "_twin_ticks", "_u_prev", "_u_slow", "_u_slow_a",
                 "_w_gap", "_was_coupled", "_x1_prev", "backlash_learn_rate", "gear", "hybrid",
                 "inconsistent", "mode", "outliers", "resets", "table", "x")

    def __init__(self, table: GainTable, *, hybrid: bool = True, ratio_tolerance: float = 0.03,
                 speed_ratio_tolerance: float = 0.2, speed_ratio_time_s: float = 1.0,
                 min_wheel_speed_rad_s: float = 0.5,
                 divergence_engine_rad_s: float = 40.0, divergence_wheel_rad_s: float = 4.0,
                 divergence_ticks: int = 25,
                 settle_periods: float = DEFAULT_SETTLE_PERIODS,
                 ratio_time_s: float = RATIO_TIME_S,
                 backlash_learn_rate: float = BACKLASH_LEARN_RATE,
                 backlash_bounds: tuple[float, float] = BACKLASH_BOUNDS,
                 claim_through_shift: bool = False,
                 consistency_engine_rad_s: float = CONSISTENCY_ENGINE_RAD_S) -> None:
        self.table = table
        self._claim_shift = claim_through_shift
        self._reengaging = True  # not seen coupled since the last (re-)initialisation
        self.hybrid = hybrid
        # the engine side's share, kept as the published correction itself (engine N m): each
        # new engine speed moves it by es_gain r0 and keeps _es_keep of it (ENGINE_SIDE_*)
        a = 1.0 - math.exp(-table.settings.engine_speed_period_s / ENGINE_SIDE_TIME_S)
        self._es_keep = 1.0 - a
        self._es_f = 0.0
        self._es_ref2 = ENGINE_SIDE_NOISE_FACTOR ** 2 * table.engine_speed_noise_var
        self._gears = tuple(_GearCoeffs(g, table.period_s, settle_periods, ratio_tolerance,
                                        table.settings.wheel_speed_period_s,
                                        (ENGINE_SIDE_SHARE if hybrid else 0.0) * a)
                            for g in table.gears)
        self._n_gears = len(self._gears)
        self._roll = table.resistance_roll_nm
        self._drag = table.resistance_drag_nm_s2
        self._speed_ratio_tol = speed_ratio_tolerance
        self._slip_a = min(1.0, table.period_s / speed_ratio_time_s)
        self._slip_f = 0.0  # low-passed slip of the gear ``_slip_gear``
        self._slip_gear = 0
        self._min_ww = min_wheel_speed_rad_s
        self._div_e = divergence_engine_rad_s
        self._div_w = divergence_wheel_rad_s
        self._div_ticks = divergence_ticks
        self._settle = 0  # ticks still to run before the torque is claimed again
        self.x = [0.0] * 6  # prior estimate x̂_k|k−1: [w_m, w_w, dtheta, theta_b, delta, v_delta]
        self.mode = int(Mode.INVALID)
        self.gear = 0
        self.resets = 0
        self.outliers = 0  # measurements not used: innovation beyond the divergence bound
        self.inconsistent = 0  # ticks not published: engine speed unexplained (CONSISTENCY_*)
        bound = consistency_engine_rad_s if hybrid and consistency_engine_rad_s > 0 else math.inf
        self._cons2 = bound * bound
        self._cons_a = table.period_s / CONSISTENCY_TIME_S
        self._cons_ms = 0.0  # running mean square of the consistent engine innovations
        self._approach_s = APPROACH_TICKS * table.period_s
        self._need_init = True
        self._slope_known = False
        # the wheel acceleration of the last completed window (SLOPE_START_WINDOW_S)
        self._acc_window = max(1, round(SLOPE_START_WINDOW_S / table.period_s))
        self._acc_n = 0
        self._acc_w0 = math.nan
        self._acc_w = math.nan
        self._div_count = 0
        self._last_torque = 0.0
        self._u_prev = 0.0  # inputs held over the last prediction (for the delayed outputs)
        self._res_prev = 0.0
        # learned: relative speed-ratio error ε (wheel / (engine / i) − 1) and the lumped
        # backlash half-size (the same at every gear: it is the final drive's and the shafts')
        self._eps = 0.0
        self._inv_ratio = 1.0
        # the linear baseline stays what a user would build without this work: nothing learned
        self._eps_a = table.period_s / ratio_time_s if hybrid else 0.0
        self._u_slow_a = table.period_s / RATIO_STEADY_TIME_S
        # learning ticks since power-on, from 50: the first gain is 1/50, not a single sample
        self._eps_n = 50
        # per gear (a gear's ratio error is its own; a rolling-radius error is every gear's, so
        # a gear not yet seen starts from the gear last driven in): [ε, learning ticks] or None
        self._eps_saved: list[list[float] | None] = [None] * len(table.gears)
        self._eps_gear = 0
        # ticks since the previous wheel-speed update, at most RATIO_MAX_GAP_TICKS: the ratio
        # is learned on the ticks a wheel speed arrives, each weighted by the time it stands for
        self._w_gap = 0
        # engine torque low-passed over RATIO_STEADY_TIME_S: the ratio is learned while the
        # engine torque stays near it (steady driving: the mean twist rate is zero there)
        self._u_slow = 0.0
        self._steady_run = 0  # ticks the engine torque has stayed near _u_slow
        self._torque_at_w = 0.0  # the torque estimate at the previous wheel-speed update
        self._was_coupled = False
        self._bl_file = table.gears[0].two_mass.backlash_half_rad
        self._bl = self._bl_kept = self._bl_file
        self._bl_min = backlash_bounds[0] * self._bl_file
        self._bl_max = backlash_bounds[1] * self._bl_file
        self.backlash_learn_rate = backlash_learn_rate if hybrid else 0.0
        self._tr = 0  # ticks since the last (re-)initialisation (transient gains)
        # the gap hypothesis after a decoupled phase (GAP_HYPOTHESIS)
        self._after_decoupled = False
        self._r2 = 0.0  # squared engine-speed innovations since the twins started
        self._twin: HybridObserver | None = None
        self._twin_out = ObserverOutputs()
        self._twin_ticks = 0
        self._x1_prev = 0.0  # posterior wheel speed of the previous contact tick
        self._e_delay_ticks = table.settings.delays_s[0] / table.period_s
        self._contact_run = 0  # consecutive contact ticks
        self._bl_run = 0  # consecutive backlash-mode ticks
        # learned EEC1 torque offset (N m, claimed − true), taken out of the engine torque
        self._beta = 0.0
        # learned EEC1 scale error, claimed − true = β + s · claimed (FREE_P_*)
        self._scale = 0.0
        # the covariance of (β, s, δ) the free-engine runs and the stays know, upper triangle
        # by rows:
        # ββ βs βδ ss sδ δδ
        # a calibrated J is known to its stderr (the table says), an uncalibrated one is not
        sd = table.engine_inertia_rel_sd
        sd = max(sd, FREE_P_INERTIA_CALIBRATED) if _isfinite(sd) else FREE_P_INERTIA
        self._fe_p0 = (FREE_P_BIAS_NM ** 2, 0.0, 0.0, FREE_P_SCALE ** 2, 0.0, sd ** 2)
        self._fe_p = list(self._fe_p0)
        self._fe_dj = 0.0  # δ, the engine inertia's relative error (learned, never applied)
        # the current backlash stay's offset errors, claimed torques and engine speeds, taken
        # in when it ends at a stop: a stay that never ends (the model in backlash mode, the
        # truth in contact on a stop: its engine innovation is the shaft torque) or ends in a
        # restart teaches nothing
        self._bias_sum = 0.0
        self._bias_u = 0.0
        self._bias_w = 0.0
        self._bias_n = 0
        # the stay's newest (error, claimed torque, engine speed), left out until older than
        # BIAS_END_TICKS: the model declares contact a little after the truth, whose torque is
        # in its last innovations
        self._bias_last: deque[tuple[float, float, float]] = deque()
        self._bias_void = False  # the loop missed ticks in this stay: it teaches nothing
        # the free engine while an AMT synchronises (FREE_*): its inertia (0: not learned),
        # the chunk being summed (engine speed at its start, NaN until one arrives; ∫(u − b ω)
        # dt; Σu; ticks) and the phase's finished chunks
        ji, bi = table.engine_inertia_kg_m2, table.engine_loss_nm_s_rad
        self._fe_j = ji if hybrid and _isfinite(ji) and _isfinite(bi) else 0.0
        self._fe_b = bi if self._fe_j else 0.0
        self._fe_chunk_ticks = max(1, round(FREE_CHUNK_S / table.period_s))
        self._fe_on = False
        self._fe_w0 = 0.0
        self._fe_int = 0.0
        self._fe_u = 0.0
        self._fe_v = 0.0  # the previous tick's u − b ω
        self._fe_n = -1  # ticks in the open chunk, -1: none open
        self._fe_sums = [0.0] * 5  # the chunk's engine speeds: n, Σt, Σt², Σr, Σt r
        self._fe_chunks: list[_Chunk] = []
        self._stuck_a = table.period_s / STUCK_TIME_S
        self._stuck_du = STUCK_STEADY_NM_S * table.period_s
        self._new_stay()
        self._leave_sign = 0.0  # stop the last contact was left at (±1), 0: none
        self._learn_win = 0  # ticks left in the window after a re-contact
        self._learn_sum = 0.0
        self._learn_sign = 0.0
        # the early-contact check: ticks left to watch the contact, its run of samples, the
        # stay's mean engine torque error, the stop's sign, and what the stay was (to resume
        # it; its length ``_early_stay`` and firings ``_early_n`` start in _new_stay)
        self._early_win = 0
        self._early_run = 0
        self._early_ref = 0.0
        self._early_sgn = 0.0
        self._early_leave = 0.0
        self._early_x2 = 0.0

    # -- learned values ----------------------------------------------------------------------

    @property
    def ratio_error_est(self) -> float:
        """Learned relative speed-ratio error: measured wheel speed / (engine speed / i) − 1."""
        return self._eps

    @property
    def backlash_half_rad_est(self) -> float:
        """Learned lumped backlash half-size (rad, wheel side), without the clutch pre-stage:
        what a restart keeps (the model's gap in this drive may be wider: the early-contact
        check widens it for the drive only)."""
        return self._bl_kept

    @property
    def torque_offset_nm_est(self) -> float:
        """Learned EEC1 torque offset (N m at the engine, claimed − true), taken out of the
        engine torque: learned in backlash mode, where no torque crosses the driveline, and
        while an AMT synchronises (``STAY_*``, ``FREE_*``)."""
        return self._beta

    def set_torque_offset(self, offset_nm: float) -> None:
        b = offset_nm if _isfinite(offset_nm) else 0.0
        self._beta = min(max(b, -BIAS_MAX_NM), BIAS_MAX_NM)

    @property
    def torque_scale_est(self) -> float:
        """Learned EEC1 scale error s (claimed − true = offset + s · claimed), taken out of the
        engine torque: learned while an AMT synchronises and, where stays come at different
        torques, in backlash mode (``FREE_*``, ``STAY_*``)."""
        return self._scale

    def set_torque_scale(self, scale: float) -> None:
        s = scale if _isfinite(scale) else 0.0
        self._scale = min(max(s, -SCALE_MAX), SCALE_MAX)

    def discard_stay(self) -> None:
        """The loop missed ticks (``EstimationPipeline.coast``): in a backlash stay the engine
        innovations after a coast are the loop's timing, not an offset or an impact; that stay
        teaches nothing and the impact check stays off in it."""
        if self.mode == _BACKLASH:
            self._bias_void = True

    def learned(self) -> dict:
        """What a restart should keep (the service writes it to its state file)."""
        self._select_ratio_gear(self._eps_gear)  # the current gear's value into the list
        by_gear = [None if s is None else s[0] for s in self._eps_saved]
        return {"backlash_half_rad_est": self._bl_kept, "ratio_error_est": self._eps,
                "ratio_error_by_gear": by_gear, "torque_offset_nm_est": self._beta,
                "torque_scale_est": self._scale, "inertia_error_est": self._fe_dj,
                "torque_filter_cov": list(self._fe_p)}

    def restore(self, learned: dict) -> None:
        """Start from values ``learned()`` returned (clamped to the bounds)."""
        self.set_ratio_error(float(learned.get("ratio_error_est", 0.0)))
        self._eps_n = 1 << 30  # a restored value is refined slowly, not averaged afresh
        by_gear = learned.get("ratio_error_by_gear")
        if isinstance(by_gear, list) and len(by_gear) == len(self._eps_saved):
            for k, e in enumerate(by_gear):
                if isinstance(e, (int, float)) and _isfinite(e):
                    self._eps_saved[k] = [min(max(float(e), -RATIO_ERROR_MAX), RATIO_ERROR_MAX),
                                          float(1 << 30)]
        self.set_backlash_half(float(learned.get("backlash_half_rad_est", self._bl_file)))
        if self.hybrid:  # the linear baseline learns nothing
            self.set_torque_offset(float(learned.get("torque_offset_nm_est", 0.0)))
            self.set_torque_scale(float(learned.get("torque_scale_est", 0.0)))
            cov = _restarted_cov(learned.get("torque_filter_cov"), self._fe_p0)
            if cov is not None:  # else (an older state file) the prior around the kept values
                self._fe_p[:] = cov
                dj = learned.get("inertia_error_est", 0.0)
                dj = float(dj) if isinstance(dj, (int, float)) and _isfinite(dj) else 0.0
                self._fe_dj = min(max(dj, -INERTIA_ERROR_MAX), INERTIA_ERROR_MAX)

    def _select_ratio_gear(self, gear: int) -> None:
        """Keep the ratio error learned in the gear driven so far, take up ``gear``'s (or, for
        a gear not seen yet, go on from the current value, learning it afresh)."""
        old = self._eps_gear
        if 1 <= old <= len(self._eps_saved):
            self._eps_saved[old - 1] = [self._eps, float(self._eps_n)]
        if 1 <= gear <= len(self._eps_saved):
            saved = self._eps_saved[gear - 1]
            if saved is None:
                self._eps_n = 50
            else:
                self.set_ratio_error(saved[0])
                self._eps_n = int(saved[1])
        self._eps_gear = gear

    def set_ratio_error(self, eps: float) -> None:
        eps = min(max(eps, -RATIO_ERROR_MAX), RATIO_ERROR_MAX) if _isfinite(eps) else 0.0
        self._eps = eps
        self._inv_ratio = 1.0 / (1.0 + eps)

    def set_backlash_half(self, half_rad: float) -> None:
        """The model's gap and the estimate a restart keeps, both (within the bounds)."""
        self._set_model_gap(half_rad)
        self._bl_kept = self._bl

    def _set_model_gap(self, half_rad: float) -> None:
        """The gap the model uses in this drive only (within the bounds)."""
        if not _isfinite(half_rad):
            half_rad = self._bl_file
        b = min(max(half_rad, self._bl_min), self._bl_max)
        self._bl = b
        for g in self._gears:
            g.alpha = g.alpha_pre + b

    def _learn_from_window(self) -> None:
        """The window after a re-contact measured the truth's gap against the model's,
        ``_bl − ½·sign·sum``. The model's gap and the kept estimate each move
        ``backlash_learn_rate`` of the way there from their own values: the model's may be
        wider for this drive (``_back_into_gap``), and pulling the kept one along to it took back
        part of what that protects (seeds 2026 / 7 / 555 after three earlier drives, median
        |ln(kept / truth)| 0.25 / 0.22 / 0.20 that way, 0.21 / 0.18 / 0.18 this way)."""
        step = 0.5 * self._learn_sign * self._learn_sum
        measured = self._bl - step
        rate = self.backlash_learn_rate
        self._set_model_gap(self._bl - rate * step)
        if _isfinite(measured):
            kept = self._bl_kept + rate * (measured - self._bl_kept)
            self._bl_kept = min(max(kept, self._bl_min), self._bl_max)

    def reset(self) -> None:
        """Forget everything, including the slope estimate."""
        self.x[:] = [0.0] * 6
        self.mode = int(Mode.INVALID)
        self.gear = 0
        self._need_init = True
        self._slope_known = False
        self._acc_w0 = self._acc_w = math.nan
        self._div_count = 0
        self._slip_gear = 0
        self._twin = None
        self._after_decoupled = False

    # -- the step ----------------------------------------------------------------------------

    def step(self, inp: ObserverInputs, out: ObserverOutputs) -> None:
        """Advance one loop period; see the module docstring.

        The state lives in locals for the whole step and every coefficient is read once: in
        CPython each attribute or item access costs about as much as a multiply-add, and the
        step is on the hot path of every tick. The prediction is ``x ← A_d x + B_d u`` written
        out row by row, each sum in column order.
        """
        we = inp.engine_speed_rad_s
        ww = inp.wheel_speed_rad_s
        u = inp.engine_torque_nm
        # the wheel acceleration for a starting slope, whatever the other inputs: the first
        # estimate may come when EC1's reference torque first arrives (every 5 s); only while
        # no slope is known (``reset`` starts it again), not on every tick of a drive
        if not self._slope_known:
            self._acc_n += 1
            if inp.wheel_speed_new and _isfinite(ww):
                if self._acc_w0 != self._acc_w0:  # NaN: the first wheel speed starts it
                    self._acc_w0 = ww
                    self._acc_n = 0
                elif self._acc_n >= self._acc_window:
                    self._acc_w = (ww - self._acc_w0) / (self._acc_n * self.table.period_s)
                    self._acc_w0 = ww
                    self._acc_n = 0
        if not (inp.valid and _isfinite(we) and _isfinite(ww) and _isfinite(u)):
            self._need_init = True
            self._twin = None
            self._fe_on = False  # a gap in the inputs: this phase measures nothing
            self._publish_invalid(out, _INVALID)
            return
        if inp.clutch_open:
            if self._fe_j:
                self._free_engine(u, we, inp.engine_speed_new)
        elif self._fe_on:
            self._end_free_phase()
        if self._scale:
            u -= self._scale * u
        u -= self._beta
        if self._eps_a:  # only what learns the ratio needs the steadiness of u
            us = self._u_slow = self._u_slow + self._u_slow_a * (u - self._u_slow)
            lim = RATIO_STEADY_SHARE * us
            du = u - us
            self._steady_run = (self._steady_run + 1 if -lim < du < lim or lim < du < -lim
                                else 0)
        gear = inp.gear
        if gear != self._eps_gear and gear > 0:
            self._select_ratio_gear(gear)
        ww *= self._inv_ratio  # the learned speed-ratio error out of the wheel speed
        g = self._gears[gear - 1] if 1 <= gear <= self._n_gears else None
        if g is None or not (inp.coupled or inp.engaged):
            self._slip_gear = 0
            coupled = False
        else:
            # Is the driveline really in gear g: the reported ratio and the speed ratio agree
            # (see the class docstring; inline, since it runs every tick)?
            r = inp.gear_ratio
            if (r == r and abs(r - g.ratio) > g.ratio_tol) or ww < self._min_ww:  # r == r: not NaN
                coupled = False
            else:
                if self._slip_gear != gear:  # a gear (re)engaged: ETC1/ETC2 say coupled
                    self._slip_gear = gear
                    self._slip_f = 0.0
                slip_f = self._slip_f
                slip_f += self._slip_a * ((we / g.i_total - ww) - slip_f)
                self._slip_f = slip_f
                coupled = abs(slip_f) <= self._speed_ratio_tol * ww
        if not coupled:
            self._track_slope_decoupled(inp, ww)
            self._need_init = True
            self._after_decoupled = True
            self._twin = None
            self._publish_invalid(out, _DECOUPLED)
            return

        if self._twin is not None:
            if self._twin_ticks > 0:
                self._twin_ticks -= 1
                self._twin.step(inp, self._twin_out)
            else:
                self._end_twin()
        x = self.x
        if self._need_init:
            self._initialise(g, u, we, ww)
            if self._after_decoupled and self.hybrid and GAP_HYPOTHESIS:
                self._start_twin(g)
                self._twin.step(inp, self._twin_out)
            self._after_decoupled = False
        elif gear != self.gear:
            self._change_gear(g, we)
        self.gear = gear
        alpha = g.alpha
        kc = g.kc
        i_tot = g.i_total
        x0, x1, x2, x3, x4, x5 = x

        if inp.coupled:
            self._reengaging = False
        if inp.coupled != self._was_coupled:
            self._was_coupled = inp.coupled
            if inp.coupled:
                self._settle = max(self._settle, g.settle_coupled_ticks)

        # 1. Eq. (7) on the prior; during the transient gains the twist is still a guess, so the
        # mode is contact and the stop is the one the torque's sign says (step 3).
        transient = self._tr < g.n_transient
        if transient:
            contact = True
        elif self.hybrid:
            h = x0 / i_tot - x1 + kc * (x2 - x3)
            if x3 >= alpha:
                contact = h > 0.0
            elif x3 <= -alpha:
                contact = h < 0.0
            else:
                contact = False
        else:
            contact = True
        co = g.contact if contact else g.backlash
        # Reversal bookkeeping for the backlash estimate: a crossing is leaving contact at one
        # stop and regaining it at the other; the window after it measures the contact point.
        if contact:
            if self.mode == _BACKLASH:
                sgn = 1.0 if x3 > 0.0 else -1.0
                if self._leave_sign == -sgn and self.backlash_learn_rate and g.learn_resolved:
                    self._learn_win = g.learn_ticks
                    self._learn_sum = 0.0
                    self._learn_sign = sgn
                ref = self._imp_sum / self._imp_n if self._imp_n else 0.0
                armed = (self.hybrid and self._early_stay >= EARLY_MIN_STAY_TICKS
                         and -BIAS_STAY_MAX_NM < ref < BIAS_STAY_MAX_NM)
                self._early_win = EARLY_WINDOW_TICKS if armed else 0
                if armed:
                    self._early_run = 0
                    self._early_ref = ref
                    self._early_sgn = sgn
                    self._early_leave = self._leave_sign
                    self._early_x2 = x2
                same_stop = self._leave_sign == sgn
                self._leave_sign = 0.0
                self._contact_run = 0
                n = self._bias_n
                if (n and not self._bias_void
                        and -BIAS_STAY_MAX_NM < self._bias_sum / n < BIAS_STAY_MAX_NM):
                    self._stay_update(g, n,
                                      same_stop and self._stay_depth < STAY_SHALLOW * alpha)
                    claimed = inp.engine_torque_nm  # this tick's input too (the prediction)
                    u = claimed - self._scale * claimed - self._beta
                self._forget_stay_sums()
            self._contact_run += 1
            self._bl_run = 0
        else:
            self._bl_run += 1
            self._early_stay += 1
            if self.mode == _CONTACT:
                self._leave_sign = 1.0 if x3 > 0.0 else -1.0
                self._new_stay()
            depth = alpha - self._leave_sign * x3
            if depth > self._stay_depth:
                self._stay_depth = depth
            if self._learn_win:
                # back into the backlash before the window ended: the contact was declared
                # early (a larger backlash); what the filter took out so far says how much
                self._learn_win = 0
                self._learn_from_window()
                alpha = g.alpha
            self._contact_run = 0
        tr = self._tr
        self._tr = tr + 1
        gains = g.transient[tr] if transient else co.gains
        x2_prior = x2

        # 2. Correction with the gain of the measurements that are new. A measurement whose
        # innovation is beyond the divergence bound is not used: one in-range glitch (a wheel
        # speed of 250 km/h in a valid frame) would otherwise put a torque far beyond the
        # driveline's limit into the estimate for half a second. Outliers on that many ticks in
        # a row mean the estimate, not the sensor, is off: reset from the measured speeds.
        e_new = inp.engine_speed_new
        w_new = inp.wheel_speed_new
        w_gap = self._w_gap + 1
        self._w_gap = (0 if w_new else w_gap if w_gap < RATIO_MAX_GAP_TICKS
                       else RATIO_MAX_GAP_TICKS)
        inconsistent = False
        if e_new or w_new:
            c = co.C
            d = co.D
            u0 = self._u_prev
            u1 = self._res_prev
            r0 = 0.0
            if e_new:
                r0 = (we - (c[0] * x0 + c[1] * x1 + c[2] * x2 + c[3] * x3 + c[4] * x4
                            + c[5] * x5 + d[0] * u0 + d[1] * u1))
                rr = r0 * r0
                if contact and not transient:
                    self._es_f = self._es_keep * self._es_f + g.es_gain * r0
                else:
                    self._es_f = 0.0
                self._r2 += rr
                ms = self._cons_ms
                if rr > self._cons2 and rr > _CONSISTENCY_K2 * ms:
                    inconsistent = True
                else:
                    self._cons_ms = ms + self._cons_a * (rr - ms)
            r1 = (ww - (c[6] * x0 + c[7] * x1 + c[8] * x2 + c[9] * x3 + c[10] * x4
                        + c[11] * x5 + d[2] * u0 + d[3] * u1)) if w_new else 0.0
            outlier = False
            if e_new and abs(r0) > self._div_e:
                e_new, r0, outlier = False, 0.0, True
            if w_new and abs(r1) > self._div_w:
                w_new, r1, outlier = False, 0.0, True
                ww = x1  # nor does the resistance input use it
            if outlier:
                self.outliers += 1
                self._div_count += 1
                if self._div_count >= self._div_ticks:
                    self.resets += 1
                    self._div_count = 0
                    self._need_init = True
            else:
                self._div_count = 0
            # (not contact: hybrid only; the linear baseline is always in contact)
            if e_new and not contact and self._bl_run >= BIAS_MIN_BACKLASH_TICKS:
                err = -g.bias_gain * r0
                if tr >= g.bias_wait:
                    last = self._bias_last
                    last.append((err, inp.engine_torque_nm, we))
                    if len(last) > BIAS_END_TICKS:
                        e_old, u_old, w_old = last.popleft()
                        self._bias_sum += e_old
                        self._bias_u += u_old
                        self._bias_w += w_old
                        self._bias_n += 1
                if -self._stuck_du < u - self._u_prev < self._stuck_du:
                    # clipped: one tick's glitch within the divergence bound does not decide
                    e = (STUCK_CLIP_NM if err > STUCK_CLIP_NM
                         else -STUCK_CLIP_NM if err < -STUCK_CLIP_NM else err)
                    stuck = self._stuck_f = self._stuck_f + self._stuck_a * (e - self._stuck_f)
                else:
                    stuck = self._stuck_f = 0.0
                # The impact check (h: θ̇_b, the direction of travel). Only past the middle of
                # the gap: a model that left its stop early sees the truth leave it later, a
                # jolt of the engine of the same sign (seed 2026 case_0016). Not in a stay the
                # loop coasted over (discard_stay): its engine innovations are the loop's timing.
                impact = False
                n = self._imp_n
                if self._bl_run >= IMPACT_MIN_TICKS and n >= 3 and not self._bias_void:
                    step = err - self._imp_sum / n
                    if (step * h > 0.0 and err * h > 0.0 and x3 * h > 0.0
                            and not -IMPACT_ENGINE_NM < step < IMPACT_ENGINE_NM):
                        self._imp_run += 1
                        if self._imp_run >= IMPACT_SAMPLES:
                            impact = True
                            x2, x3 = self._on_stop(g, step, x0, x1)
                            self._imp_run = 0
                    else:
                        self._imp_run = 0
                if not impact:
                    self._imp_sum += err
                    self._imp_n = n + 1
                if (not impact and not -STUCK_ENGINE_NM < stuck < STUCK_ENGINE_NM
                        and self._bl_run >= STUCK_MIN_TICKS):
                    # unless the model is on its way there: a late re-contact, not a stuck one
                    # (h of Eq. (7) above, θ̇_b in backlash mode; not contact: it was computed)
                    stop = alpha if stuck > 0.0 else -alpha
                    rate = h * self.table.period_s
                    if (stop - x3) * rate <= 0.0 or abs(stop - x3) > STUCK_ARRIVE_TICKS * abs(rate):
                        x2, x3 = self._to_stop(g, stuck, x0, x1)
            if e_new and contact and self._early_win and self._early_n < EARLY_MAX_PER_STAY:
                # the early-contact check: the engine torque error, against the stay's mean,
                # the wrong way for the stop (−(err − ref)·sgn, err = −bias_gain r0)
                self._early_win -= 1
                miss = (self._early_ref + g.bias_gain * r0) * self._early_sgn
                lim = EARLY_SHARE * abs(self._last_torque) / i_tot
                if miss > (lim if lim > EARLY_MIN_NM else EARLY_MIN_NM):
                    self._early_run += 1
                    if self._early_run >= EARLY_SAMPLES:
                        contact = False
                        co = g.backlash
                        gains = co.gains
                        x2, x3, alpha = self._back_into_gap(g, x2, x3)
                else:
                    self._early_run = 0
            # K is 6 x 2 row-major; with one measurement new only its column is used
            if e_new and w_new:
                K = gains[0]
                x0 += K[0] * r0 + K[1] * r1
                x1 += K[2] * r0 + K[3] * r1
                x2 += K[4] * r0 + K[5] * r1
                x3 += K[6] * r0 + K[7] * r1
                x4 += K[8] * r0 + K[9] * r1
                x5 += K[10] * r0 + K[11] * r1
            elif e_new:
                K = gains[1]
                x0 += K[0] * r0
                x1 += K[2] * r0
                x2 += K[4] * r0
                x3 += K[6] * r0
                x4 += K[8] * r0
                x5 += K[10] * r0
            elif w_new:
                K = gains[2]
                x0 += K[1] * r1
                x1 += K[3] * r1
                x2 += K[5] * r1
                x3 += K[7] * r1
                x4 += K[9] * r1
                x5 += K[11] * r1
        if x3 > alpha:
            x3 = alpha
        elif x3 < -alpha:
            x3 = -alpha
        if self._learn_win:
            # the twist the filter had to add after the re-contact, in the direction of travel,
            # is how much earlier the truth made contact: 2 Δα of relative angle (ref. [3])
            self._learn_sum += x2 - x2_prior
            self._learn_win -= 1
            if not self._learn_win:
                old = alpha
                self._learn_from_window()
                alpha = g.alpha
                x3 = self._learn_sign * alpha  # at the stop, the elastic twist kept
                x2 += self._learn_sign * (alpha - old)

        # 3. Eq. (3) on the posterior.
        if contact:
            torque = g.c * (x0 / i_tot - x1 + kc * (x2 - x3))
            if transient and self.hybrid and (torque > 0.0) != (x3 > 0.0):
                x2 -= 2.0 * x3  # to the other stop, the elastic twist (the torque) kept
                x3 = -x3
            # The speed-ratio error, learned in steady contact: there the mean of
            # ω_e/i − ω_w is the twist rate, which the change of the torque estimate gives;
            # what is left over is the ratio error (relative to the wheel speed).
            # The engine speed is on average ``_e_delay`` old: its lag behind an accelerating
            # wheel side is taken out with the wheel side's estimated acceleration.
            # From power-on the estimate is a running mean (gain 1/n), so a first value is
            # there within seconds; then an exponential mean over ``ratio_time_s``.
            if (w_new and self._eps_a and self._contact_run > RATIO_CONTACT_TICKS
                    and self._steady_run > g.ratio_wait
                    and not self._settle and inp.coupled and ww > RATIO_MIN_WHEEL_RAD_S
                    and abs(torque) > RATIO_MIN_ENGINE_TORQUE_NM * i_tot):
                lag = (x1 - self._x1_prev) * self._e_delay_ticks
                d = (we / i_tot + lag - ww) / ww
                # Steady only: a ringing driveline (the estimate twisting faster than 2 % of
                # the wheel speed since the last wheel speed) gives a few samples of a swing,
                # a biased mean. The twist rate selects; it is not subtracted from the
                # mismatch, which would close a loop in which any ratio error with a
                # drifting torque estimate fits.
                twist_rate = (torque - self._torque_at_w) * g.rim_rate / w_gap
                if -0.05 < d < 0.05 and abs(twist_rate) < RATIO_RINGING_SHARE * ww:
                    n = self._eps_n = self._eps_n + w_gap
                    a = w_gap / n if n * self._eps_a < 1.0 else min(1.0, w_gap * self._eps_a)
                    eps = self._eps - a * d  # set_ratio_error, inline: it runs most ticks
                    eps = (RATIO_ERROR_MAX if eps > RATIO_ERROR_MAX
                           else -RATIO_ERROR_MAX if eps < -RATIO_ERROR_MAX else eps)
                    self._eps = eps
                    self._inv_ratio = 1.0 / (1.0 + eps)
            self._x1_prev = x1
            if w_new:
                self._torque_at_w = torque
        else:
            torque = 0.0
        if not (_isfinite(torque) and _isfinite(x4)):
            x[:] = (x0, x1, x2, x3, x4, x5)
            self._need_init = True
            self.resets += 1
            self._publish_invalid(out, _INVALID)
            return
        self._last_torque = torque
        mode = _CONTACT if contact else _BACKLASH
        self.mode = mode
        settling = self._settle
        if settling:
            self._settle -= 1
        if settling or not (inp.coupled or (self._claim_shift and not self._reengaging)):
            out.shaft_torque_nm = math.nan
            out.valid = False
            if not inp.coupled:
                mode = _DECOUPLED  # published; ``self.mode`` keeps the filter's own
        elif inconsistent:
            out.shaft_torque_nm = math.nan
            out.valid = False
            self.inconsistent += 1
        elif (not contact and h != 0.0  # h: Eq. (7)'s θ̇_b, computed whenever not contact
              and 0.0 <= ((alpha if h > 0.0 else -alpha) - x3) / h < self._approach_s):
            out.shaft_torque_nm = math.nan  # the truth may be on the stop already
            out.valid = False
        else:
            if contact and self._es_f:
                ms = self._cons_ms
                ref2 = self._es_ref2
                torque += (self._es_f if ms <= ref2 else self._es_f * ref2 / ms) * i_tot
            out.shaft_torque_nm = torque
            out.valid = True
        out.road_slope_rad = x4
        out.mode = mode
        out.engine_speed_rad_s = x0
        out.wheel_speed_rad_s = x1
        out.backlash_pos_rad = x3
        out.gear = gear
        out.resets = self.resets
        out.backlash_half_rad_est = self._bl_kept
        out.ratio_error_est = self._eps
        out.torque_offset_nm_est = self._beta
        out.torque_scale_est = self._scale

        # 4. Prediction; the resistance is a known input evaluated at the measured wheel speed.
        roll = self._roll if ww > 0.0 else (-self._roll if ww < 0.0 else 0.0)
        res = -roll - self._drag * ww * abs(ww)
        a = co.Ad
        b = co.Bd
        x[0] = (a[0] * x0 + a[1] * x1 + a[2] * x2 + a[3] * x3 + a[4] * x4 + a[5] * x5
                + b[0] * u + b[1] * res)
        x[1] = (a[6] * x0 + a[7] * x1 + a[8] * x2 + a[9] * x3 + a[10] * x4 + a[11] * x5
                + b[2] * u + b[3] * res)
        x[2] = (a[12] * x0 + a[13] * x1 + a[14] * x2 + a[15] * x3 + a[16] * x4 + a[17] * x5
                + b[4] * u + b[5] * res)
        # the slope block [δ, v_δ] is a random walk of its own (checked in _ModeCoeffs)
        x[4] = a[28] * x4 + a[29] * x5
        x[5] = a[34] * x4 + a[35] * x5
        self._u_prev = u
        self._res_prev = res
        if not self.hybrid:
            x[3] = 0.0
        elif contact:
            x[3] = x3  # held at ±α exactly; rounding in A_d must not move it off the stop
        else:
            tb = (a[18] * x0 + a[19] * x1 + a[20] * x2 + a[21] * x3 + a[22] * x4 + a[23] * x5
                  + b[6] * u + b[7] * res)
            x[3] = alpha if tb > alpha else (-alpha if tb < -alpha else tb)

    # -- pieces ------------------------------------------------------------------------------

    def _resistance(self, ww: float) -> float:
        """Known input of the wheel side: rolling resistance and air drag (N m, load < 0)."""
        roll = self._roll if ww > 0.0 else (-self._roll if ww < 0.0 else 0.0)
        return -roll - self._drag * ww * abs(ww)

    def _initialise(self, g: _GearCoeffs, u: float, we: float, ww: float) -> None:
        """Start (again) from the measured speeds and the quasi-static shaft torque; the slope
        estimate is kept, since the road does not change when a gear engages."""
        x = self.x
        torque = u * g.i_total
        tb = (g.alpha if torque >= 0.0 else -g.alpha) if self.hybrid else 0.0
        x[0] = we
        x[1] = ww
        x[3] = tb
        x[2] = tb + torque / g.k
        if not self._slope_known:
            x[4] = self._starting_slope(g, u, we, ww)
        x[5] = 0.0
        self._u_prev = u
        self._res_prev = self._resistance(ww)
        self._slope_known = True
        self._need_init = False
        self._div_count = 0
        self._settle = g.settle_ticks
        self._reengaging = True
        self._tr = 0
        self._contact_run = 0
        self._leave_sign = 0.0
        self._learn_win = 0
        self._early_win = 0
        self._forget_stay_sums()
        self._new_stay()

    def _starting_slope(self, g: _GearCoeffs, u: float, we: float, ww: float) -> float:
        """The slope the wheel-side balance says at this moment, the driveline quasi-static
        (SLOPE_START_WINDOW_S): both sides accelerate with the wheels, the shaft carries
        i (u − b ω_e) less the engine side's share of that acceleration. 0 (a level road)
        until one window of wheel speeds has passed."""
        a = self._acc_w
        if not _isfinite(a):
            return 0.0
        p = self.table.gear(g.gear).two_mass
        i = p.i_total
        push = i * (u - p.b_total * we) + self._resistance(ww) - p.b_wheel * ww
        slope = (push - (p.j_wheel_side + p.j_engine_side * i * i) * a) / p.slope_gain
        return SLOPE_START_MAX_RAD if slope > SLOPE_START_MAX_RAD else (
            -SLOPE_START_MAX_RAD if slope < -SLOPE_START_MAX_RAD else slope)

    def _start_twin(self, g: _GearCoeffs) -> None:
        """The gap hypothesis (GAP_HYPOTHESIS): a copy of this just-initialised observer, in
        the middle of the gap with no twist and its mode switch free from the first tick (no
        transient gains, which hold contact)."""
        twin = object.__new__(HybridObserver)
        for name in HybridObserver.__slots__:
            v = getattr(self, name)
            if name not in ("_gears", "table") and isinstance(v, (list, dict, deque)):
                v = copy.deepcopy(v)  # the learners' own lists, not the gain table's
            setattr(twin, name, v)
        twin._twin = None
        twin.x[2] = twin.x[3] = 0.0
        twin._tr = g.n_transient
        twin._r2 = self._r2 = 0.0
        self._twin = twin
        self._twin_ticks = g.settle_ticks

    def _end_twin(self) -> None:
        """The settling time is over: go on with the model whose engine speeds fit better."""
        twin = self._twin
        self._twin = None
        if twin._r2 < self._r2:
            for name in HybridObserver.__slots__:
                if name not in ("_twin", "_twin_out", "_twin_ticks"):
                    setattr(self, name, getattr(twin, name))

    def _forget_stay_sums(self) -> None:
        """What the stay being summed would teach the offset filter: nothing yet."""
        self._bias_sum = 0.0
        self._bias_u = 0.0
        self._bias_w = 0.0
        self._bias_n = 0
        self._bias_last.clear()
        self._bias_void = False

    def _new_stay(self) -> None:
        """A backlash stay begins: the stuck, impact and early-contact checks start from
        nothing."""
        self._early_n = 0
        self._early_stay = 0  # backlash ticks of this stay (_bl_run runs on through a restart)
        # this stay's engine innovation as an engine torque error, low-passed (STUCK_TIME_S)
        self._stuck_f = 0.0
        # the impact check: this stay's engine torque error so far, and its run of steps
        self._imp_sum = 0.0
        self._imp_n = 0
        self._imp_run = 0
        self._stay_depth = 0.0  # how far the model went from the stop it left (rad)

    def _on_stop(self, g: _GearCoeffs, engine_nm: float, x0: float, x1: float,
                 ) -> tuple[float, float]:
        """The twist and backlash position that carry ``engine_nm · i`` on the stop of its
        sign; Eq. (7) then holds the contact (or lets go, if the truth leaves the stop)."""
        x3 = g.alpha if engine_nm > 0.0 else -g.alpha
        x2 = x3 + (engine_nm * g.i_total - g.c * (x0 / g.i_total - x1)) / g.k
        self._stuck_f = 0.0
        return x2, x3

    def _to_stop(self, g: _GearCoeffs, stuck_nm: float, x0: float, x1: float,
                 ) -> tuple[float, float]:
        """The truth is in contact while the model is in the gap: the engine innovation of
        ``stuck_nm`` (engine N m) is the shaft torque ``stuck_nm · i`` on the stop of its sign
        (``_on_stop``). The stay teaches neither the offset nor the backlash size (it was no
        crossing). A late arrival (the impact check) is a crossing and keeps both."""
        self._bias_void = True
        self._leave_sign = 0.0
        return self._on_stop(g, stuck_nm, x0, x1)

    def _back_into_gap(self, g: _GearCoeffs, x2: float, x3: float,
                       ) -> tuple[float, float, float]:
        """The early-contact check fired: the relative angle the model travelled since its
        contact was the truth's gap, not twist. The model goes on in its gap from there (no
        twist), the gap at least EARLY_MARGIN wider for this drive; the stay it left resumes,
        so the check of a late model and the backlash window of the real contact still run.
        The estimate a restart keeps learns from those windows only: a firing only ever
        widens, and moving it by the angle travelled ratcheted it up drive by drive (seed 2026
        case 171, truth 0.018 rad: 0.056 after 3 earlier drives, 0.10 after 12)."""
        travel = (x2 - self._early_x2) * self._early_sgn
        step = EARLY_STEP * self._bl_file
        travel = 0.0 if travel < 0.0 else step if travel > step else travel
        pos = x3 + self._early_sgn * travel
        half = abs(pos) * (1.0 + EARLY_MARGIN) - g.alpha_pre
        if half > self._bl:
            self._set_model_gap(half)
        alpha = g.alpha
        x3 = pos if -alpha < pos < alpha else (alpha if pos > 0.0 else -alpha)
        self._early_n += 1
        self._learn_win = 0
        self._bl_run = self._early_stay + self._contact_run
        self._contact_run = 0
        self._leave_sign = self._early_leave
        self._early_win = 0
        return x3, x3, alpha

    def _change_gear(self, g: _GearCoeffs, we: float) -> None:
        """A gear change without a decoupled phase (a power shift): the engine speed jumps with
        the ratio, the wheel side does not; keep the torque estimate continuous by re-expressing
        the twist for the new stiffness and ratio."""
        x = self.x
        torque = self._last_torque
        old = self._gears[self.gear - 1]
        # α is per gear (it includes the clutch pre-stage zone): keep θ_b at the stop it is at,
        # or at the same relative position inside the gap
        if x[3] >= old.alpha:
            x[3] = g.alpha
        elif x[3] <= -old.alpha:
            x[3] = -g.alpha
        else:
            x[3] *= g.alpha / old.alpha
        x[0] = we
        x[2] = x[3] + (torque - g.c * (x[0] / g.i_total - x[1])) / g.k

    def _free_engine(self, u: float, we: float, new: bool) -> None:
        """One tick of a free-engine phase (``FREE_*``). The engine speed less the balance's
        integral, ``ω − ∫(u − b ω) dt / J``, falls at offset/J: a least-squares line through
        a chunk's engine speeds gives its offset. Two speeds alone are as far apart in time
        as the frames' jitter says (±1 ms of 50 ms: ±4 % of J ω̇, 20 N m in an upshift)."""
        v = u - self._fe_b * we
        dt = self.table.period_s
        if not self._fe_on:
            self._fe_on = True
            self._fe_chunks.clear()
            self._fe_n = -1  # no chunk open until an engine speed comes
        elif self._fe_n >= 0:
            # trapezoids: the torque falls by hundreds of N m within a chunk as the clutch opens
            self._fe_int += 0.5 * (self._fe_v + v) * dt
            self._fe_u += u
            self._fe_n += 1
        self._fe_v = v
        if not new:
            return
        if self._fe_n < 0:
            self._free_engine_restart(we)
            return
        t = self._fe_n * dt
        r = we - self._fe_w0 - self._fe_int / self._fe_j
        sm = self._fe_sums
        sm[0] += 1.0
        sm[1] += t
        sm[2] += t * t
        sm[3] += r
        sm[4] += t * r
        if self._fe_n >= self._fe_chunk_ticks and sm[0] >= 3.0:
            den = sm[0] * sm[2] - sm[1] * sm[1]
            if den > 0.0:
                error = -self._fe_j * (sm[0] * sm[4] - sm[1] * sm[3]) / den
                # J ω̇ = (u − b ω) − error, both as the chunk's means
                self._fe_chunks.append(_Chunk(error, self._fe_u / self._fe_n,
                                              self._fe_int / t - error))
            self._free_engine_restart(we)  # this speed starts the next chunk too

    def _free_engine_restart(self, we: float) -> None:
        """Open a chunk at this engine speed (its first point: t = 0, r = 0)."""
        self._fe_n = 0
        self._fe_int = self._fe_u = 0.0
        self._fe_w0 = we
        self._fe_sums[:] = (1.0, 0.0, 0.0, 0.0, 0.0)

    def _end_free_phase(self) -> None:
        """The free-engine phase is over: its chunks that agree (``FREE_AGREE_NM``), if enough,
        update the offset, scale and inertia estimates (``FREE_P_*``)."""
        self._fe_on = False
        chunks = _chunks_an_inertia_error_explains(self._fe_chunks)
        self._fe_chunks.clear()
        if len(chunks) < FREE_MIN_CHUNKS:
            return
        root_n = math.sqrt(len(chunks))
        for c in chunks:
            self._free_update(c.error_nm, c.torque_nm, c.inertia_nm,
                              root_n * math.hypot(FREE_R_NM, FREE_JITTER * c.inertia_nm))

    def _stay_update(self, g: _GearCoeffs, n: int, shallow: bool = False) -> None:
        """A backlash stay of ``n`` counted ticks ended at a stop (``shallow``: the one it left,
        hardly leaving it): its mean error, taken against the β and s it ran with, into the
        (β, s, δ) filter (``STAY_*``). In the gap the engine side turns free, so an engine
        inertia off by δ errs by δ times the engine's share of its J ω̇ = u − ε − b ω: that
        is δ's regressor, or the filter takes it for a scale error of EEC1, which contact
        then applies. Without it the learned scale followed the truth's engine inertia
        (correlation 0.35–0.47 on seeds 2026, 7, 4242) rather than its scale (0.17–0.22), and
        after 12 drives of seed 2026's trucks it was off by a p90 of 3.8 % (2.8 with it)."""
        u = self._bias_u / n
        r_nm = math.hypot(STAY_R_NM, STAY_R_TICKS_NM / n)
        if not g.learn_resolved:
            r_nm *= STAY_UNRESOLVED_FACTOR
        if shallow:
            r_nm *= STAY_SHALLOW_FACTOR
        # the stay's errors are of the engine torque with β and s u taken out
        error = self._bias_sum / n + self._beta + self._scale * u
        a = 0.0
        if self._fe_j:  # δ's regressor: the engine's own share of the engine side's J ω̇
            j1 = self.table.gear(g.gear).two_mass.j_engine_side
            a = (self._fe_j / j1) * (u - error - self._fe_b * self._bias_w / n)
        self._free_update(error, u, a, r_nm)

    def _free_update(self, error: float, u: float, a: float, r_nm: float) -> None:
        """One measurement of claimed − true = β + s u + δ J ω̇ into the (β, s, δ) filter."""
        pbb, pbs, pbd, pss, psd, pdd = self._fe_p
        ph0 = pbb + u * pbs + a * pbd  # P hᵀ, h = [1, u, J ω̇]
        ph1 = pbs + u * pss + a * psd
        ph2 = pbd + u * psd + a * pdd
        known = ph0 + u * ph1 + a * ph2  # h P hᵀ: how well the error here is known
        floor = FREE_P_BIAS_MIN_NM * FREE_P_BIAS_MIN_NM
        if known < floor:  # as a random walk of β would have it (P stays positive)
            pbb += floor - known
            ph0 += floor - known
            known = floor
        sv = known + r_nm * r_nm
        innovation = error - (self._beta + self._scale * u + self._fe_dj * a)
        k0, k1, k2 = ph0 / sv, ph1 / sv, ph2 / sv
        self.set_torque_offset(self._beta + k0 * innovation)
        self.set_torque_scale(self._scale + k1 * innovation)
        self._fe_dj += k2 * innovation
        self._fe_p[:] = (pbb - k0 * ph0, pbs - k0 * ph1, pbd - k0 * ph2,
                         pss - k1 * ph1, psd - k1 * ph2, pdd - k2 * ph2)

    def _track_slope_decoupled(self, inp: ObserverInputs, ww: float) -> None:
        """With no torque through the driveline the wheel side rolls freely: keep estimating the
        slope from the wheel speed with the backlash-mode model (zero shaft torque)."""
        if not self._slope_known or not (ww == ww):
            return
        g = self._gears[(self.gear or 1) - 1]
        co = g.backlash
        x = self.x
        if inp.wheel_speed_new:
            K = co.gains[2]
            r1 = ww - x[1]
            x[1] += K[3] * r1
            x[4] += K[9] * r1
            x[5] += K[11] * r1
        res = self._resistance(ww)
        a = co.Ad
        b = co.Bd
        x1, x4, x5 = x[1], x[4], x[5]
        x[1] = a[7] * x1 + a[10] * x4 + a[11] * x5 + b[3] * res
        x[4] = a[28] * x4 + a[29] * x5
        x[5] = a[34] * x4 + a[35] * x5

    def _publish_invalid(self, out: ObserverOutputs, mode: int) -> None:
        self.mode = mode
        out.mode = mode
        out.valid = False
        out.shaft_torque_nm = math.nan
        out.road_slope_rad = self.x[4] if self._slope_known else math.nan
        out.engine_speed_rad_s = self.x[0]
        out.wheel_speed_rad_s = self.x[1]
        out.backlash_pos_rad = self.x[3]
        out.gear = self.gear
        out.resets = self.resets
        out.backlash_half_rad_est = self._bl_kept
        out.ratio_error_est = self._eps
        out.torque_offset_nm_est = self._beta
        out.torque_scale_est = self._scale


class StaticEstimator:
    """Baseline: shaft torque = engine torque × i_tr × i_D while coupled; no slope."""

    def __init__(self, table: GainTable) -> None:
        self._ratios = tuple(g.two_mass.i_total for g in table.gears)
        self.resets = 0
        self.outliers = 0
        self.inconsistent = 0

    def step(self, inp: ObserverInputs, out: ObserverOutputs) -> None:
        ok = inp.valid and inp.coupled and 1 <= inp.gear <= len(self._ratios)
        torque = inp.engine_torque_nm * self._ratios[inp.gear - 1] if ok else math.nan
        # a finite torque near the float limit overflows to inf through the ratio
        ok = ok and math.isfinite(torque)
        out.valid = ok
        out.mode = int(Mode.CONTACT if ok else (Mode.DECOUPLED if inp.valid else Mode.INVALID))
        out.shaft_torque_nm = torque if ok else math.nan
        out.road_slope_rad = math.nan
        out.engine_speed_rad_s = inp.engine_speed_rad_s
        out.wheel_speed_rad_s = inp.wheel_speed_rad_s
        out.backlash_pos_rad = 0.0
        out.gear = inp.gear
        out.backlash_half_rad_est = math.nan
        out.ratio_error_est = math.nan
        out.torque_offset_nm_est = math.nan
        out.torque_scale_est = math.nan


def make_estimator(kind: str, table: GainTable, *, settle_periods: float = DEFAULT_SETTLE_PERIODS,
                   claim_through_shift: bool = False,
                   consistency_engine_rad_s: float = CONSISTENCY_ENGINE_RAD_S,
                   ) -> HybridObserver | StaticEstimator:
    """``hybrid`` (the paper), ``linear`` (contact model only) or ``static``."""
    if kind in ("hybrid", "linear"):
        return HybridObserver(table, hybrid=kind == "hybrid", settle_periods=settle_periods,
                              claim_through_shift=claim_through_shift,
                              consistency_engine_rad_s=consistency_engine_rad_s)
    if kind == "static":
        return StaticEstimator(table)
    raise ValueError(f"unknown observer {kind!r}: expected hybrid, linear or static")
