"""The two-mass observer model with the physical backlash model and road slope (Sections 2–3).

State ``x = [θ̇_m, θ̇_w, Δθ, θ_b, δ, v_δ]`` with ``Δθ = θ_m/(i_tr i_D) − θ_w``; inputs
``u = [engine torque, resistance torque at the wheel]`` (N m). Everything is derived from the
8-mass vehicle parameters; nothing here is typed in separately.

How the printed equations are read (ERRATA.md):

- Eq. (4) first case uses ``θ̇_m/(i_tr i_D)``, so all three cases share ``h(x)`` of Eq. (6).
- ``A_bl`` row 4 is ``h(x)`` of Eq. (6)/(13): ``+1/(i_tr i_D)`` in column 1.
- Eq. (9) first line is ``J_EngTrDiff · θ̈_m = u − b_total θ̇_m``.
- Rolling resistance is ``F = m g c_r (1 + c_v v)``, ``v = r_w θ̇_w``: the constant part and the
  air drag ``½ ρ c_w A (r_w θ̇_w)²`` are a *known input* (column 2 of B), evaluated from the
  measured wheel speed each step; the ``c_v`` part is linear in ``θ̇_w`` and sits in A.
- ``B`` puts the engine torque into row 1 as ``1/J_EngTrDiff``; ``C`` measures rows 1 and 2.
"""

from __future__ import annotations

import math

import numpy as np

from driveline_rt.offline.model.eight_mass import chain_inertias, element_ratios
from driveline_rt.onboard.gain_table import TwoMassParams
from driveline_rt.params import ELEMENT_NAMES, VehicleParams

N_STATES = 6
N_INPUTS = 2
N_OUTPUTS = 2
STATE_NAMES: tuple[str, ...] = ("w_m", "w_w", "dtheta", "theta_b", "delta", "v_delta")
IDX_WM, IDX_WW, IDX_DTHETA, IDX_THETA_B, IDX_DELTA, IDX_VDELTA = range(N_STATES)


def reflection_factors(params: VehicleParams, gear: int) -> np.ndarray:
    """For each of the 7 elements, the ratio between its downstream shaft and the wheel axle.

    An element of stiffness ``k`` on a shaft turning ``ρ`` times faster than the wheels acts as
    ``k ρ²`` at the wheel side.
    """
    r = element_ratios(params, gear)
    rho = np.ones(len(r))
    for j in range(len(r) - 2, -1, -1):
        rho[j] = rho[j + 1] * r[j + 1]
    return rho


def derive_two_mass(params: VehicleParams, gear: int) -> TwoMassParams:
    """Reduce the 8-mass chain of ``gear`` to the paper's two-mass model (Fig. 2).

    ``J_EngTrDiff`` sums the engine, clutch and transmission-input inertias and the output-side
    masses reflected by ``1/i_tr²``; the wheel side lumps wheels, tyres and the vehicle. The
    elastic elements (Kelvin–Voigt spring-dampers) are combined in series at the wheel side:
    compliances add, ``1/(k + jωc) = Σ_j 1/(k_j ρ_j² + jω c_j ρ_j²)``, which to first order in
    ω gives ``1/k_drivel = Σ_j 1/(k_j ρ_j²)`` and ``c_drivel = k_drivel² Σ_j c_j ρ_j²/(k_j ρ_j²)²``.
    (Adding the dampers' reciprocals as if they stood alone would let the weakest damper of a
    stiff element dominate and make ``k/c`` in h(x) several times too large.)

    Losses follow the same split as the inertias: the engine's and the transmission's (masses
    1 and 4) act on the engine side, ``b_total = b_e + b_tr/i_tr²``; the final-drive loss acts
    about the wheel axle on mass 7, downstream of the half shafts, so it belongs to the wheel
    side (``b_wheel``, next to the ``c_v`` rolling term) and not into ``b_total``: reflected to
    the engine it would be subtracted from the shaft torque, which carries it in the chain.

    The backlash half-size ``α`` is the lumped backlash plus half the soft zone of the clutch
    damper's pre-stage, at the wheel side: the main stage carries the torque, the pre-stage
    (tens of N m over several degrees) is a near torque-free zone the engine crosses at every
    torque reversal, just like the backlash, so the two are traversed together. Its width is
    the distance between the zero crossings of the two outer (main-stage) lines of the damper
    characteristic, divided by ``i_tr i_D``. (Clutch *stiffness* stays in ``k_drivel``.)

    The measured wheel speed is the rim's (mass 7), which sits between the half shafts and the
    tyres. With the rim's inertia neglected against the vehicle's, its angle is
    ``θ_w + T/k_tyres = θ_w + β Δθ_elastic`` with ``β = k_drivel/k_tyres``; ``rim_share``
    carries ``β`` for the output matrix of the contact mode (``design.gains``).
    """
    i_tr = params.gear_ratio(gear)
    i_d = params.transmission.final_drive_ratio
    inert = chain_inertias(params, gear)
    j1 = inert[0] + inert[1] + inert[2] + (inert[3] + inert[4] + inert[5]) / i_tr**2
    j2 = inert[6] + inert[7]
    rho2 = reflection_factors(params, gear) ** 2
    k = np.array([getattr(params.stiffness_nm_rad, n) for n in ELEMENT_NAMES])
    c = np.array([getattr(params.damping_nm_s_rad, n) for n in ELEMENT_NAMES])
    k_drivel = 1.0 / float(np.sum(1.0 / (k * rho2)))
    c_drivel = k_drivel**2 * float(np.sum((c * rho2) / (k * rho2) ** 2))
    losses = params.losses_nm_s_rad
    # The final-drive loss acts about the wheel axle; reflected to the engine it is b/(i_tr i_D)².
    b_total = losses.engine + losses.transmission / i_tr**2
    veh = params.vehicle
    m_g = veh.mass_kg * veh.gravity_m_s2
    r_w = veh.wheel_radius_m
    return TwoMassParams(
        gear=gear,
        i_total=i_tr * i_d,
        j_engine_side=float(j1),
        j_wheel_side=float(j2),
        k_drivel=k_drivel,
        c_drivel=c_drivel,
        b_total=float(b_total),
        b_wheel=(m_g * veh.rolling_resistance * veh.rolling_speed_coeff_s_m * r_w**2
                 + losses.final_drive),
        slope_gain=m_g * r_w,
        alpha=params.backlash.half_rad + 0.5 * clutch_soft_zone_rad(params) / (i_tr * i_d),
        rim_share=k_drivel / params.stiffness_nm_rad.tyres,
        backlash_half_rad=params.backlash.half_rad,
    )


def clutch_soft_zone_rad(params: VehicleParams) -> float:
    """Width (rad, engine side) of the clutch damper's pre-stage zone: the distance between
    the twists at which the outermost segments of the characteristic cross zero torque."""
    x = params.clutch_damper.twist_rad
    y = params.clutch_damper.torque_nm
    hi = x[-1] - y[-1] * (x[-1] - x[-2]) / (y[-1] - y[-2])
    lo = x[0] - y[0] * (x[1] - x[0]) / (y[1] - y[0])
    return max(hi - lo, 0.0)


def h_row(p: TwoMassParams) -> np.ndarray:
    """``a_bldyn`` of Eq. (6): ``h(x) = θ̇_m/i − θ̇_w + (k/c)(Δθ − θ_b)``."""
    kc = p.k_drivel / p.c_drivel
    return np.array([1.0 / p.i_total, -1.0, kc, -kc, 0.0, 0.0])


def a_contact(p: TwoMassParams) -> np.ndarray:
    """``A_co`` of Section 3 with Eq. (3) substituted into Eqs. (1)–(2); row 4 is zero (Eq. 7)."""
    i, k, c = p.i_total, p.k_drivel, p.c_drivel
    j1, j2 = p.j_engine_side, p.j_wheel_side
    A = np.zeros((N_STATES, N_STATES))
    A[0] = [-(c / i**2 + p.b_total) / j1, (c / i) / j1, -(k / i) / j1, (k / i) / j1, 0.0, 0.0]
    A[1] = [(c / i) / j2, -(c + p.b_wheel) / j2, k / j2, -k / j2, -p.slope_gain / j2, 0.0]
    A[2] = [1.0 / i, -1.0, 0.0, 0.0, 0.0, 0.0]
    A[4, 5] = 1.0
    return A


def a_backlash(p: TwoMassParams) -> np.ndarray:
    """``A_bl``: the two sides rotate freely (Eq. 9), row 4 is ``h(x)`` (Eq. 13, ERRATA sign)."""
    A = np.zeros((N_STATES, N_STATES))
    A[0, 0] = -p.b_total / p.j_engine_side
    A[1, 1] = -p.b_wheel / p.j_wheel_side
    A[1, 4] = -p.slope_gain / p.j_wheel_side
    A[2] = [1.0 / p.i_total, -1.0, 0.0, 0.0, 0.0, 0.0]
    A[3] = h_row(p)
    A[4, 5] = 1.0
    return A


def b_matrix(p: TwoMassParams) -> np.ndarray:
    """Engine torque into row 1, the known resistance torque (negative for a load) into row 2."""
    B = np.zeros((N_STATES, N_INPUTS))
    B[0, 0] = 1.0 / p.j_engine_side
    B[1, 1] = 1.0 / p.j_wheel_side
    return B


def c_matrix() -> np.ndarray:
    """Measured outputs: engine speed and wheel speed."""
    C = np.zeros((N_OUTPUTS, N_STATES))
    C[0, 0] = 1.0
    C[1, 1] = 1.0
    return C


def c_measured(p: TwoMassParams, mode: str) -> np.ndarray:
    """What the sensors see in ``mode``: engine speed, and the *rim* speed.

    ``c_matrix`` measures the lumped wheel side; the wheel-speed sensor sits on the rim, inside
    the driveline compliance at the share ``β = rim_share`` from the vehicle end (see
    ``derive_two_mass``), so in contact its speed is ``θ̇_w + β (θ̇_m/i − θ̇_w)`` (``θ̇_b = 0``).
    In backlash the shaft carries no torque, the tyre untwists (within the ~18 Hz rim mode) and
    the rim turns with the wheel side: ``c_matrix``.
    """
    C = c_matrix()
    if mode == "contact":
        C[1, 0] = p.rim_share / p.i_total
        C[1, 1] = 1.0 - p.rim_share
    return C


def shaft_torque(p: TwoMassParams, x: np.ndarray, theta_b_dot: float = 0.0) -> float:
    """Eq. (3): ``k (Δθ − θ_b) + c (θ̇_m/i − θ̇_w − θ̇_b)``, wheel side, N m."""
    return p.k_drivel * (x[2] - x[3]) + p.c_drivel * (x[0] / p.i_total - x[1] - theta_b_dot)


def resistance_torque(params: VehicleParams, wheel_speed_rad_s: float) -> float:
    """The known-input part of the driving resistance at the wheel axle (N m, negative = load):
    constant rolling resistance and quadratic air drag, with the sign of the motion."""
    veh = params.vehicle
    r = veh.wheel_radius_m
    v = r * wheel_speed_rad_s
    roll = veh.mass_kg * veh.gravity_m_s2 * veh.rolling_resistance * r
    drag = 0.5 * veh.air_density_kg_m3 * veh.drag_area_m2 * v * abs(v) * r
    return -(math.copysign(roll, v) if v != 0.0 else 0.0) - drag
