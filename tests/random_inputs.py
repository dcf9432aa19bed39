"""Random admissible inputs for every generated function (shared by tests and bench/).

Each generator returns a dict input-name -> array with a leading axis ``n`` (matrices as
``(n, rows, cols)``), drawn inside the admissible region: rotations from random unit
quaternions, gains inside their derived conditions, and a share of hard cases (VP near an
obstacle's ``r_in``, PSPM constraint active, small ``lambda``).
"""

from __future__ import annotations

import numpy as np

from quadstep import paper_numpy

N_OBSTACLES = 4


def controller(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    gains = np.array([paper_numpy.random_gains(rng) for _ in range(n)])
    R = np.array([paper_numpy.random_rotation(rng) for _ in range(n)])
    lam = rng.uniform(0.3, 3.0, n) * gains[:, 0] * gains[:, 1]
    small = rng.random(n) < 0.2  # lambda small (but positive, as Theorem 1 assumes)
    lam[small] = rng.uniform(1e-3, 0.05, small.sum()) * gains[small, 0] * gains[small, 1]
    out = {
        name: rng.normal(size=(n, 3))
        for name in ("x", "xdot", "xd", "xd_dot", "xd_ddot", "xd_dddot")
    }
    return {
        "x": out["x"],
        "xdot": out["xdot"],
        "R": R,
        "lam": lam,
        "xd": out["xd"],
        "xd_dot": out["xd_dot"],
        "xd_ddot": out["xd_ddot"],
        "xd_dddot": out["xd_dddot"],
        "w3": rng.normal(size=n),
        "gains": gains,
    }


def filter_step(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "qbar": rng.normal(size=(n, 3)),
        "qbar_dot": rng.normal(size=(n, 3)),
        "q": rng.normal(size=(n, 3)),
        "bp": rng.uniform(0.2, 20.0, n),
        "dt": rng.uniform(0.0, 0.1, n),
    }


def obstacles_and_point(
    rng: np.random.Generator, n: int, gap_exponents: tuple[float, float] = (-2.0, -1.0)
) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle tables (n, 6, N) and VP positions, 30 % of them just outside r_in.

    The near share sits at ``r_in (1 + 10^u)``, ``u`` uniform in ``gap_exponents``: 1 % to
    10 % of r_in by default.  Closer in, single Hessian entries are sums of terms
    ~ (r_in/gap)^2 larger than themselves, so two correct double implementations differ
    per entry by that factor times the unit roundoff (see tests/equivalence_test.py).
    """
    obs = np.zeros((n, 6, N_OBSTACLES))
    p = rng.normal(size=(n, 3))
    for j in range(N_OBSTACLES):
        obs[:, 0:3, j] = rng.normal(size=(n, 3)) * 1.5
        obs[:, 3, j] = rng.uniform(0.2, 0.6, n)
        obs[:, 4, j] = obs[:, 3, j] + rng.uniform(0.3, 1.5, n)
        obs[:, 5, j] = np.where(rng.random(n) < 0.8, rng.uniform(0.1, 2.0, n), 0.0)
    near = rng.random(n) < 0.3
    j0 = 0
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    gap = obs[:, 3, j0] * 10 ** rng.uniform(*gap_exponents, n)
    p_near = obs[:, 0:3, j0] + (obs[:, 3, j0] + gap)[:, None] * direction
    p[near] = p_near[near]
    obs[near, 5, j0] = rng.uniform(0.1, 2.0, near.sum())
    # Keep every sample outside every active r_in (inside, outputs are NaN by design).
    for _ in range(50):
        d = np.linalg.norm(p[:, :, None] - obs[:, 0:3, :], axis=1)
        bad = np.any((d <= obs[:, 3, :] * 1.001) & (obs[:, 5, :] > 0), axis=1) & ~near
        if not bad.any():
            break
        p[bad] = rng.normal(size=(bad.sum(), 3)) * 3
    # Near samples: drop other obstacles that would contain p.
    d = np.linalg.norm(p[:, :, None] - obs[:, 0:3, :], axis=1)
    obs[:, 5, :] = np.where(d <= obs[:, 3, :] * 1.001, 0.0, obs[:, 5, :])
    return obs, p


def vp(
    rng: np.random.Generator, n: int, gap_exponents: tuple[float, float] = (-2.0, -1.0)
) -> dict[str, np.ndarray]:
    obs, p = obstacles_and_point(rng, n, gap_exponents)
    return {
        "p": p,
        "qbar": rng.normal(size=(n, 3)),
        "qbar_dot": rng.normal(size=(n, 3)),
        "qbar_ddot": rng.normal(size=(n, 3)),
        "eta": rng.uniform(0.2, 10.0, n),
        "obstacles": obs,
    }


def haptic(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "xdot": rng.normal(size=(n, 3)),
        "grad_phi": rng.normal(size=(n, 3)) * 3,
        "eta": rng.uniform(0.2, 10.0, n),
    }


def master(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "q": rng.normal(size=(n, 3)) * 0.1,
        "qdot": rng.normal(size=(n, 3)),
        "ybar": rng.normal(size=(n, 3)) * 0.1,
        "B": rng.uniform(0.1, 3, (n, 3)),
        "K1": rng.uniform(1, 50, (n, 3)),
        "K": rng.uniform(1, 100, (n, 3)),
    }


def pspm(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    q = rng.normal(size=(n, 3)) * 0.1
    K = 10 ** rng.uniform(0, 3, (n, 3))
    iso = rng.random(n) < 0.2
    K[iso] = K[iso, :1]
    ybar_prev = q + rng.normal(size=(n, 3)) * 0.01
    y = q + rng.normal(size=(n, 3)) * 10 ** rng.uniform(-3, -0.5, (n, 1))
    E_prev = 10 ** rng.uniform(-6, -1, n)
    E_prev[rng.random(n) < 0.1] = 0.0
    Dmin_prev = np.where(rng.random(n) < 0.5, 10 ** rng.uniform(-6, -2, n), 0.0)
    E_max = 10 ** rng.uniform(-3, 0, n)
    # Degenerate: empty reservoir and ybar_prev = q, y elsewhere (the constraint binds).
    degenerate = rng.random(n) < 0.05
    E_prev[degenerate] = 0.0
    Dmin_prev[degenerate] = 0.0
    ybar_prev[degenerate] = q[degenerate]
    return {
        "E_prev": E_prev,
        "Dmin_prev": Dmin_prev,
        "q_tk": q,
        "y_k": y,
        "ybar_prev": ybar_prev,
        "K": K,
        "E_max": E_max,
    }


def dmin(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    lo = rng.normal(size=(n, 3)) * 0.1
    T = rng.uniform(0.001, 0.5, n)
    T[rng.random(n) < 0.1] = 0.0
    return {
        "B": rng.uniform(0.1, 3, (n, 3)),
        "q_hi": lo + rng.uniform(0, 0.1, (n, 3)),
        "q_lo": lo,
        "T": T,
    }


def gain_margins(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    gains = np.array([paper_numpy.random_gains(rng) for _ in range(n)])
    gains[:, 6] *= np.where(rng.random(n) < 0.3, rng.uniform(1.0, 3.0, n), 1.0)  # some fail (6)
    return {
        "gains": gains,
        "eta": rng.uniform(0.1, 10, n),
        "bp": rng.uniform(0.2, 10, n),
        "epsbar": rng.uniform(0.01, 20, n),
    }


GENERATORS = {
    "qs_controller": controller,
    "qs_filter_step": filter_step,
    "qs_vp": vp,
    "qs_haptic": haptic,
    "qs_master": master,
    "qs_pspm": pspm,
    "qs_dmin": dmin,
    "qs_gain_margins": gain_margins,
}
