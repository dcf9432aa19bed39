"""Verification data for the generated functions: random admissible inputs, the independent
numpy reference outputs (:mod:`quadstep.paper_numpy`) and how they are compared (shared by
``quadstep build``, tests/equivalence_test.py and bench/).

Inputs: each generator returns a dict input-name -> array with a leading axis ``n`` (matrices as
``(n, rows, cols)``), drawn inside the admissible region: rotations from random unit
quaternions, gains inside their derived conditions, and a share of hard cases (VP near an
obstacle's ``r_in``, PSPM constraint active, small ``lambda``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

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


# ---- references and comparison -------------------------------------------------------

#: Float variant vs double (tests/equivalence_test.py): max |f32 - f64| / max(1, |f64|).
#: Stated in advance: 4x the maximum observed on the calibration seed 777 (N = 10 000),
#: then tested on the fresh seed 12345.  The largest are driven by conditioning, not by the
#: generator: small lambda in w = c/lambda (controller), k' = b'^2 up to 400 in qbar_ddot
#: (filter), and (r_in/gap)^2 amplification near an obstacle (vp).
FLOAT_BOUNDS = {
    "qs_controller": 5e-4,
    "qs_filter_step": 3e-4,
    "qs_vp": 4e-3,
    "qs_haptic": 2e-6,
    "qs_master": 6e-6,
    "qs_pspm": 2e-6,
    "qs_dmin": 2e-6,
    "qs_gain_margins": 2e-4,
}


#: Output columns compared normwise (relative to max(1, largest entry of the block)):
#: qs_vp's pdddot (cols 6-8), hess (13-21) and hess_dot (22-30).  Single entries of these are
#: sums of terms up to ~1e4 times larger than themselves (e.g. H_ii = phi'' n_i^2 +
#: (phi'/d)(1 - n_i^2) near r_in), so *any* two correct double implementations differ there by
#: that factor times the unit roundoff; every other output is compared entry by entry.
NORMWISE_BLOCKS = {
    "qs_vp": [(6, 9), (13, 22), (22, 31)],
    # qs_vp's layout without hess_dot: what the onboard runtime's pieces compute
    "qs_vp_pieces": [(6, 9), (13, 22)],
}


def relative_error(got: np.ndarray, ref: np.ndarray, name: str = "") -> float:
    """Largest error per element relative to ``max(1, |ref|)`` (normwise in the
    :data:`NORMWISE_BLOCKS` of ``name``); NaN where both are NaN counts as 0."""
    got = np.asarray(got, dtype=float).reshape(len(ref), -1)
    ref = np.asarray(ref, dtype=float).reshape(len(ref), -1)
    both_nan = np.isnan(got) & np.isnan(ref)
    scale = np.maximum(1.0, np.abs(ref))
    for lo, hi in NORMWISE_BLOCKS.get(name, []):
        scale[:, lo:hi] = np.maximum(1.0, np.max(np.abs(ref[:, lo:hi]), axis=1, keepdims=True))
    err = np.abs(got - ref) / scale
    err[both_nan] = 0.0
    return float(np.max(err)) if err.size else 0.0


def flat_outputs(outputs: Sequence[np.ndarray]) -> np.ndarray:
    """A batch's outputs as one ``(n, columns)`` array (matrices column-major, as the C)."""
    n = len(outputs[0])
    return np.concatenate(
        [
            np.asarray(o, dtype=float).reshape(n, -1, order="C")
            if np.ndim(o) < 3
            else np.asarray(o, dtype=float).transpose(0, 2, 1).reshape(n, -1)
            for o in outputs
        ],
        axis=1,
    )


def c_batch(library: Any, name: str, inputs: dict[str, np.ndarray]) -> list[np.ndarray]:
    """The compiled ``name`` (:mod:`quadstep.codegen.bindings`) on a batch of ``inputs``."""
    fn = library.function(name)
    # as given: the bindings refuse what is not real numbers (a cast here would drop the
    # imaginary part of a complex input with only a warning)
    return fn.batch(*(inputs[arg] for arg in fn.input_names))


def numpy_twin(name: str, rec: dict[str, Any]) -> Callable[[], Any] | None:
    """The :mod:`quadstep.paper_numpy` twin of ``name`` bound to one record (input name ->
    value): a call without arguments returning that function's outputs; ``None`` for a
    function without a twin (``qs_gain_margins``)."""
    calls = {
        "qs_controller": lambda: paper_numpy.controller(
            rec["x"], rec["xdot"], rec["R"], rec["lam"], rec["xd"], rec["xd_dot"],
            rec["xd_ddot"], rec["xd_dddot"], rec["w3"], tuple(rec["gains"]),
        ),
        "qs_filter_step": lambda: paper_numpy.filter_step(
            rec["qbar"], rec["qbar_dot"], rec["q"], rec["bp"], rec["dt"]
        ),
        "qs_vp": lambda: paper_numpy.vp(
            rec["p"], rec["qbar"], rec["qbar_dot"], rec["qbar_ddot"], rec["eta"], rec["obstacles"]
        ),
        "qs_haptic": lambda: paper_numpy.haptic(rec["xdot"], rec["grad_phi"], rec["eta"]),
        "qs_master": lambda: paper_numpy.master(
            rec["q"], rec["qdot"], rec["ybar"], rec["B"], rec["K1"], rec["K"]
        ),
        "qs_pspm": lambda: paper_numpy.pspm(
            rec["E_prev"], rec["Dmin_prev"], rec["q_tk"], rec["y_k"], rec["ybar_prev"],
            rec["K"], rec["E_max"],
        ),
        "qs_dmin": lambda: paper_numpy.dmin(rec["B"], rec["q_hi"], rec["q_lo"], rec["T"]),
    }  # fmt: skip
    return calls.get(name)


def numpy_call(name: str, rec: dict[str, Any]) -> Any:
    """:func:`numpy_twin` of ``name`` on ``rec``, called (``None`` without a twin)."""
    twin = numpy_twin(name, rec)
    return None if twin is None else twin()


def _flat_row(name: str, out: Any) -> np.ndarray:
    """One :func:`numpy_call` result in the column layout of :func:`flat_outputs`."""
    if name == "qs_controller":
        lamdot, w, v_e = out
        return np.concatenate([[lamdot], w, v_e])
    if name == "qs_vp":
        pdot, pddot, pdddot, grad, phi, hess, hdot = out
        return np.concatenate(
            [pdot, pddot, pdddot, grad, [phi], np.ravel(hess, order="F"), np.ravel(hdot, order="F")]
        )
    if name == "qs_pspm":
        ybar, E, projected, disc = out
        return np.concatenate([ybar, [E, projected, disc]])
    if name == "qs_filter_step":
        return np.concatenate(out)
    if name == "qs_dmin":
        return np.array([out])
    return np.asarray(out, dtype=float)  # qs_haptic, qs_master: one vector


def numpy_reference(name: str, inp: dict[str, np.ndarray]) -> np.ndarray:
    """The independent :mod:`quadstep.paper_numpy` outputs of ``name`` for the batch ``inp``
    (the layout of :func:`flat_outputs`), record by record."""
    n = len(next(iter(inp.values())))
    return np.array(
        [_flat_row(name, numpy_call(name, {k: v[i] for k, v in inp.items()})) for i in range(n)]
    )
