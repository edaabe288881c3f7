"""Discretisation and constant (steady-state) Kalman gains of the reduced observer models.

Runtime form. The observer runs the *filter* (current-estimate) form each tick ``k``::

    x̂_k|k   = x̂_k|k−1 + M_s (y_s − C_s x̂_k|k−1)      (only the measurements s that are new)
    x̂_k+1|k = A_d x̂_k|k + B_d u_k

``M`` is MATLAB's ``kalman``/``dlqe`` gain. python-control's ``dlqe`` returns the *predictor*
gain ``L = A_d M`` of ``x̂_k+1|k = A_d x̂_k|k−1 + B_d u + L (y − C x̂_k|k−1)``; both describe the
same filter (tests check ``A_d M == dlqe(...)[0]``).

Multi-rate measurements. Engine speed and wheel speed arrive on the bus at their own periods
(EEC1 10–20 ms, HRW 20 ms, EBC2 100 ms), a multiple of the loop period or not. The gains are the
converged solution of the *periodic* Riccati recursion over the measurement pattern, so a
measurement that arrives every n-th tick gets the larger gain it deserves; one gain per
measurement subset {engine and wheel, engine only, wheel only}.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

SUBSETS: dict[str, tuple[int, ...]] = {"both": (0, 1), "engine": (0,), "wheel": (1,)}


def zoh(A: np.ndarray, B: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation via the augmented matrix exponential.

    .. math:: \\exp\\left(\\begin{bmatrix}A & B\\\\0 & 0\\end{bmatrix} T\\right)
              = \\begin{bmatrix}A_d & B_d\\\\0 & I\\end{bmatrix}
    """
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = A
    aug[:n, n:] = B
    e = scipy.linalg.expm(aug * period_s)
    return e[:n, :n], e[:n, n:]


def van_loan_q(A: np.ndarray, Qc: np.ndarray, period_s: float) -> np.ndarray:
    """Discrete process-noise covariance ``∫₀ᵀ e^{Aτ} Q_c e^{Aᵀτ} dτ`` (Van Loan's method)."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Qc
    M[n:, n:] = A.T
    e = scipy.linalg.expm(M * period_s)
    phi_t = e[n:, n:]
    Qd = phi_t.T @ e[:n, n:]
    return 0.5 * (Qd + Qd.T)


def measurement_pattern(period_s: float, engine_period_s: float, wheel_period_s: float,
                        max_ticks: int = 1000) -> list[tuple[int, ...]]:
    """Which outputs are measured on each tick of one hyperperiod of the two sensor periods."""
    n_e = max(1, round(engine_period_s / period_s))
    n_w = max(1, round(wheel_period_s / period_s))
    hyper = math.lcm(n_e, n_w)
    if hyper > max_ticks:
        raise ValueError(f"measurement hyperperiod of {hyper} ticks is too long")
    pattern = []
    for t in range(hyper):
        s = tuple(i for i, n in ((0, n_e), (1, n_w)) if t % n == 0)
        pattern.append(s)
    return pattern


@dataclass(frozen=True)
class KalmanDesign:
    """Gains (reduced coordinates) and figures of merit of one mode's constant-gain filter."""

    gains: dict[str, np.ndarray]  # subset → (n_r × 2), columns of unmeasured outputs zero
    spectral_radius: float  # of (I − M C) A_d with both measurements every tick
    periodic_spectral_radius: float  # of the error propagation over one measurement hyperperiod
    P_prior: np.ndarray  # converged a-priori covariance at the pattern's start (transient gains)


def _gain(P: np.ndarray, C: np.ndarray, R: np.ndarray, rows: tuple[int, ...]) -> np.ndarray:
    Cs = C[list(rows)]
    Rs = R[np.ix_(rows, rows)]
    S = Cs @ P @ Cs.T + Rs
    Ks = np.linalg.solve(S.T, (P @ Cs.T).T).T
    K = np.zeros((P.shape[0], C.shape[0]))
    K[:, list(rows)] = Ks
    return K


def steady_state_filter_gain(Ad: np.ndarray, C: np.ndarray, Qd: np.ndarray,
                             R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Filter-form gain ``M = P Cᵀ (C P Cᵀ + R)⁻¹`` from the discrete algebraic Riccati equation
    ``P = A P Aᵀ − A P Cᵀ (C P Cᵀ + R)⁻¹ C P Aᵀ + Q`` (P is the a-priori covariance)."""
    P = scipy.linalg.solve_discrete_are(Ad.T, C.T, Qd, R)
    return _gain(P, C, R, tuple(range(C.shape[0]))), P


def periodic_kalman(Ad: np.ndarray, C: np.ndarray, Qd: np.ndarray, R: np.ndarray,
                    pattern: list[tuple[int, ...]], tol: float = 1e-12,
                    max_cycles: int = 200000) -> KalmanDesign:
    """Converge the Riccati recursion over the periodic measurement ``pattern``."""
    n = Ad.shape[0]
    M_full, P_full = steady_state_filter_gain(Ad, C, Qd, R)
    P = P_full.copy()
    for _ in range(max_cycles):
        P0 = P.copy()
        for rows in pattern:
            if rows:
                K = _gain(P, C, R, rows)
                IKC = np.eye(n) - K @ C
                P = IKC @ P @ IKC.T + K @ R @ K.T  # Joseph form: stays symmetric positive
            P = Ad @ P @ Ad.T + Qd
        if np.max(np.abs(P - P0)) <= tol * max(1.0, np.max(np.abs(P))):
            break
    else:  # pragma: no cover - the pattern always converges for a detectable pair
        raise RuntimeError("periodic Riccati recursion did not converge")
    gains: dict[str, np.ndarray] = {}
    Pt = P.copy()
    monodromy = np.eye(n)
    for rows in pattern:
        if rows:
            K = _gain(Pt, C, R, rows)
            name = next(k for k, v in SUBSETS.items() if v == rows)
            gains.setdefault(name, K)
            IKC = np.eye(n) - K @ C
            Pt = IKC @ Pt @ IKC.T + K @ R @ K.T
            monodromy = Ad @ IKC @ monodromy
        else:
            monodromy = Ad @ monodromy
        Pt = Ad @ Pt @ Ad.T + Qd
    # Subsets the nominal pattern never produces (e.g. a wheel speed without an engine speed on
    # the same tick) still happen on a real bus; give them the gain of the pattern's start.
    for name, rows in SUBSETS.items():
        gains.setdefault(name, _gain(P, C, R, rows))
    rho = float(np.max(np.abs(np.linalg.eigvals((np.eye(n) - M_full @ C) @ Ad))))
    rho_p = float(np.max(np.abs(np.linalg.eigvals(monodromy))))
    return KalmanDesign(gains=gains, spectral_radius=rho, periodic_spectral_radius=rho_p,
                        P_prior=P)


def transient_gains(Ad: np.ndarray, C: np.ndarray, Qd: np.ndarray, R: np.ndarray,
                    pattern: list[tuple[int, ...]], P0: np.ndarray,
                    n_ticks: int) -> list[dict[str, np.ndarray]]:
    """The time-varying Kalman gains of the first ``n_ticks`` after a (re-)initialisation.

    The Riccati recursion starts from the a-priori covariance ``P0`` (large where the initial
    state is a guess) and runs along the nominal measurement ``pattern``; tick ``j`` gets, for
    every measurement subset, the gain ``M_s = P_j C_sᵀ (C_s P_j C_sᵀ + R_s)⁻¹`` of its prior
    ``P_j``, while ``P`` is updated with the subset the pattern has on that tick:

    .. math:: P_{j+1} = A_d (I − M C) P_j (I − M C)ᵀ A_dᵀ + A_d M R Mᵀ A_dᵀ + Q_d
    """
    n = Ad.shape[0]
    P = 0.5 * (P0 + P0.T)
    out: list[dict[str, np.ndarray]] = []
    for j in range(n_ticks):
        out.append({name: _gain(P, C, R, rows) for name, rows in SUBSETS.items()})
        rows = pattern[j % len(pattern)]
        if rows:
            K = _gain(P, C, R, rows)
            IKC = np.eye(n) - K @ C
            P = IKC @ P @ IKC.T + K @ R @ K.T
        P = Ad @ P @ Ad.T + Qd
    return out


def pad_gain(K_reduced: np.ndarray, kept: tuple[int, ...], n_states: int) -> np.ndarray:
    """Augment a reduced gain with zero rows for the unobservable states (Section 3.1)."""
    K = np.zeros((n_states, K_reduced.shape[1]))
    K[list(kept)] = K_reduced
    return K
