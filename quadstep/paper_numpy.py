"""Independent numpy reference of the paper's equations (second oracle for generated C).

Everything here is written by hand from the paper
*Backstepping Control of Quadrotor-Type UAVs and Its Application to Teleoperation over
the Internet* (``shared/paper/000_1c760176ebdd9951.txt``), with no SymPy and no
import from the ``quadstep`` package, so that a mistake in the symbolic derivation cannot
be copied into the reference.  The compiled C generated from SymPy is compared against
these functions to ``1e-12``.

Where the printed paper is wrong the equation is re-derived by hand; every such place is
marked ``PAPER ERRATUM`` in a comment.  Summary:

* Eq. (10) prints ``v_dot = -m xd_ddot - b xd_dot + k e_dot + (b/m)(-lam R e3 + m g e3)``.
  Differentiating ``v = -m xd_ddot + m g e3 + b e_dot + k e`` along the model (1) with
  ``delta = 0`` gives ``v_dot = -m xd_dddot - b xd_ddot + k e_dot + (b/m)(-lam R e3 + m g e3)``:
  each desired-trajectory derivative is one order too low in the print.
* The paper writes the third derivative with a doubled double dot (``\\ddot{\\ddot{x}}_d``
  in Sec. 3 and Theorem 1, ``\\ddot{\\ddot{p}}`` in (14)), which literally reads as a fourth
  derivative; it is the third derivative throughout (that is all (10) and (13)-(14) need).
* The expression printed for ``dV2/dt`` after (7) has ``-(b/2) e_dot' e_dot``; with (5) it is
  ``-(b - eps m) e_dot' e_dot``.  (Checked in the self-test via :func:`error_system_matrix`.)
* After (6): "the condition for Q > 0 always implied by that for P > 0" is reversed: (6) is
  exactly Q > 0 and it implies P > 0 (``det = m (k + eps (b - eps m)) > 0``).  After (7):
  "eps is chosen according to (16)" should read (6).
* The paper prints no example potential ("An example of such phi_o is" is followed by
  nothing) and says it should "converge to zero as ||p - p_o|| -> 0" where ``-> infinity``
  (beyond a radius) is meant.  The project's potential is used instead, see
  :func:`radial_profile`.
* Prop. 1 writes ``d phi^2 / dp_i dp_i`` and ``d phi^3 / dp_i dp_i dp_k`` for the second and
  third partial derivatives ``d^2 phi / dp_i dp_j`` and ``d^3 phi / dp_i dp_j dp_k``.
* In (12) "critically damped" for ``s^2 + 2 b' s + k'`` means ``k' = b'^2`` (double pole at
  ``-b'``); the paper leaves it implicit.
* ``D_min`` of the PSPM reuses ``q_bar`` for the per-axis maximum of ``q`` over the interval,
  which clashes with the filter output ``q_bar`` of (12); here the arguments are ``q_hi`` /
  ``q_lo``.

Conventions: NED frame, ``e3 = (0, 0, 1)``; matrices are plain ``(3, 3)`` arrays; the
controller gains are the tuple ``(m, g, b, k, gamma, alpha, eps)``.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

__all__ = [
    "E3",
    "Gains",
    "check_gains",
    "controller",
    "dmin",
    "error_system_matrix",
    "filter_step",
    "haptic",
    "master",
    "potential",
    "potential_hess_dot",
    "pspm",
    "quaternion_to_rotation",
    "radial_profile",
    "random_gains",
    "random_rotation",
    "skew",
    "vp",
]

Gains = tuple[float, float, float, float, float, float, float]
"""Controller gains ``(m, g, b, k, gamma, alpha, eps)``."""

E3 = np.array([0.0, 0.0, 1.0])
"""Down direction of the NED frame, ``e3`` of (1)."""


# ---------------------------------------------------------------------------------------
# (1)-(2), (3), (7)-(10): backstepping controller
# ---------------------------------------------------------------------------------------


def _array(value: object, name: str, shape: tuple[int, ...] = (3,)) -> np.ndarray:
    """``value`` as a float array of exactly ``shape``: numpy would broadcast a scalar to
    ``(x, x, x)``, parse strings and turn ``None`` into NaN, so this reference of the
    generated code takes nothing but real numbers of the documented shape."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"{name} must be real numbers, got {type(value).__name__}")
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr.astype(float)


def skew(a: np.ndarray) -> np.ndarray:
    """Skew-symmetric operator ``S(a)`` of (2), with ``S(a) b = a x b``.

    Parameters
    ----------
    a : ndarray, shape (3,)
        Vector.

    Returns
    -------
    ndarray, shape (3, 3)
        ``S(a)``.
    """
    a = _array(a, "a")
    return np.array(
        [
            [0.0, -a[2], a[1]],
            [a[2], 0.0, -a[0]],
            [-a[1], a[0], 0.0],
        ]
    )


def controller(
    x: np.ndarray,
    xdot: np.ndarray,
    R: np.ndarray,
    lam: float,
    xd: np.ndarray,
    xd_dot: np.ndarray,
    xd_ddot: np.ndarray,
    xd_dddot: np.ndarray,
    w3: float,
    gains: Gains,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Backstepping law (3), (8)-(10): thrust rate and body angular rates.

    Parameters
    ----------
    x, xdot : ndarray, shape (3,)
        UAV position and velocity in NED [m, m/s], state of (1).
    R : ndarray, shape (3, 3)
        Attitude, body NED frame w.r.t. inertial NED frame, state of (2).
    lam : float
        Current thrust ``lambda`` [N] (the controller's own state, integrated from
        ``lamdot``); must be non-zero for (9) to be solvable.
    xd, xd_dot, xd_ddot, xd_dddot : ndarray, shape (3,)
        Desired trajectory and its first three time derivatives.
    w3 : float
        Yaw rate [rad/s], passed through (not used for position control, Sec. 3).
    gains : tuple of float
        ``(m, g, b, k, gamma, alpha, eps)`` of (1), (3), (7), (6).

    Returns
    -------
    lamdot : float
        ``d lambda / dt`` from the third row of (9).
    w : ndarray, shape (3,)
        ``(w1, w2, w3)`` with ``w1, w2`` from the first two rows of (9).
    v_e : ndarray, shape (3,)
        Control generation error ``v_e = lambda R e3 - v`` of (3).

    Notes
    -----
    ``v := -m xd_ddot + m g e3 + b e_dot + k e`` with ``e = x - xd`` (3).  Its derivative is
    taken along the model (1) with ``delta = 0``, eliminating ``x_ddot``:
    ``e_ddot = (-lambda R e3 + m g e3)/m - xd_ddot`` and
    ``v_dot = -m xd_dddot + b e_ddot + k e_dot``.  Then
    ``v_bar = v_dot + alpha v + gamma (e_dot + eps e)`` (8), and because
    ``S(w) e3 = (w2, -w1, 0)``, (8) is ``R (lambda w2, -lambda w1, lamdot + alpha lambda) =
    v_bar``, i.e. (9).
    """
    m, g, b, k, gamma, alpha, eps = (float(c) for c in gains)
    x = _array(x, "x")
    xdot = _array(xdot, "xdot")
    R = _array(R, "R", (3, 3))
    xd_ddot = _array(xd_ddot, "xd_ddot")
    xd_dddot = _array(xd_dddot, "xd_dddot")
    lam = float(lam)

    e = x - _array(xd, "xd")
    edot = xdot - _array(xd_dot, "xd_dot")
    thrust = lam * (R @ E3)  # lambda R e3
    v = -m * xd_ddot + m * g * E3 + b * edot + k * e  # (3)
    v_e = thrust - v  # (3)

    # PAPER ERRATUM (10): the print has -m xd_ddot - b xd_dot; differentiating v along (1)
    # by hand (delta = 0) gives -m xd_dddot - b xd_ddot (written here via e_ddot).
    eddot = (-thrust + m * g * E3) / m - xd_ddot  # (1) with delta = 0
    vdot = -m * xd_dddot + b * eddot + k * edot
    vbar = vdot + alpha * v + gamma * (edot + eps * e)  # (8)

    c = R.T @ vbar  # (9): c = (lam w2, -lam w1, lamdot + alpha lam)
    with np.errstate(divide="ignore", invalid="ignore"):
        w1 = -np.float64(c[1]) / np.float64(lam)
        w2 = np.float64(c[0]) / np.float64(lam)
    lamdot = float(c[2] - alpha * lam)
    w = np.array([w1, w2, float(w3)])
    return lamdot, w, v_e


def error_system_matrix(
    m: float, b: float, k: float, gamma: float, alpha: float, eps: float
) -> np.ndarray:
    """Per-axis closed-loop matrix of (4) and (7) for the state ``(e, e_dot, v_e)``.

    Parameters
    ----------
    m, b, k : float
        Mass, damping and spring gains of (3)-(4).
    gamma, alpha, eps : float
        Backstepping gains of (7) and the cross-term weight of ``V1`` (6).

    Returns
    -------
    ndarray, shape (3, 3)
        ``A`` with ``d/dt (e, e_dot, v_e) = A (e, e_dot, v_e)`` on each axis, from
        ``m e_ddot + b e_dot + k e = -v_e`` (4) and
        ``v_e_dot = gamma (e_dot + eps e) - alpha v_e`` (7).
    """
    # PAPER ERRATUM (after (7)): with this A, dV2/dt = -(b - eps m) e_dot^2 - eps k e^2
    # - (alpha/gamma) v_e^2; the print's "-(b/2) e_dot^2" is wrong (see the self-test).
    return np.array(
        [
            [0.0, 1.0, 0.0],
            [-k / m, -b / m, -1.0 / m],
            [gamma * eps, gamma, -alpha],
        ]
    )


# ---------------------------------------------------------------------------------------
# (12): dynamic-extension filter, exact step
# ---------------------------------------------------------------------------------------


def filter_step(
    qbar: np.ndarray, qbar_dot: np.ndarray, q: np.ndarray, bp: float, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact solution of the critically damped filter (12) over ``dt`` with ``q`` held.

    Parameters
    ----------
    qbar, qbar_dot : ndarray, shape (3,)
        Filter state at the start of the step.
    q : ndarray, shape (3,)
        Received master position ``q(k)`` (held constant over the step).
    bp : float
        ``b'`` of (12); critical damping sets ``k' = b'^2``.
    dt : float
        Step length [s].

    Returns
    -------
    qbar_new, qbar_dot_new, qbar_ddot_new : ndarray, shape (3,)
        State after ``dt`` and ``qbar_ddot`` evaluated from (12) at the new state.

    Notes
    -----
    Computed with ``scipy.linalg.expm`` of the companion matrix
    ``[[0, 1], [-k', -2 b']]`` applied to the deviation from the equilibrium ``(q, 0)``;
    this is deliberately a different computation than the closed form
    ``(c1 + c2 t) exp(-b' t)``.
    """
    qbar = _array(qbar, "qbar")
    qbar_dot = _array(qbar_dot, "qbar_dot")
    q = _array(q, "q")
    bp = float(bp)
    # PAPER ERRATUM (12): "critically damped" is left implicit; for s^2 + 2 b' s + k' it
    # means a double pole at -b', i.e. k' = b'^2.
    kp = bp * bp
    A = np.array([[0.0, 1.0], [-kp, -2.0 * bp]])
    Phi = scipy.linalg.expm(A * float(dt))
    dev = np.vstack([qbar - q, qbar_dot])  # (2, 3): one column per axis
    new = Phi @ dev
    qbar_new = new[0] + q
    qbar_dot_new = new[1].copy()
    qbar_ddot_new = kp * (q - qbar_new) - 2.0 * bp * qbar_dot_new  # (12)
    return qbar_new, qbar_dot_new, qbar_ddot_new


# ---------------------------------------------------------------------------------------
# Obstacle potential phi_o (project design) and (11), (13), (14)
# ---------------------------------------------------------------------------------------


def radial_profile(
    d: float, r_in: float, r_out: float, gain: float
) -> tuple[float, float, float, float]:
    """Radial potential ``phi(d)`` and its first three derivatives in ``d``.

    Parameters
    ----------
    d : float
        Distance ``||p - p_o||`` to the obstacle centre [m].
    r_in, r_out : float
        Inner (collision) and outer (influence) radii, ``r_in < r_out``.
    gain : float
        ``G >= 0`` (``G <= 0``: an unused slot, as in the generated code).

    Returns
    -------
    phi, dphi, d2phi, d3phi : float
        ``phi(d)``, ``phi'(d)``, ``phi''(d)``, ``phi'''(d)``.  ``phi = 0`` (and all
        derivatives 0) if ``G <= 0`` or ``d >= r_out``; ``phi = inf`` and the derivatives
        NaN if ``d <= r_in``.

    Notes
    -----
    PAPER ERRATUM: the paper prints no example potential; this is the project's design.
    With ``sigma = (r_out - d)/(r_out - r_in)`` and ``f(sigma) = sigma^4 / (1 - sigma)``,
    ``phi = G f(sigma)``.  Derivatives by hand, kept in factored form (no cancellation for
    small ``sigma``)::

        f'   = sigma^3 (4 - 3 sigma) / (1 - sigma)^2
        f''  = 2 sigma^2 (6 - 8 sigma + 3 sigma^2) / (1 - sigma)^3
        f''' = 6 sigma (4 - 6 sigma + 4 sigma^2 - sigma^3) / (1 - sigma)^4

    (equivalently ``f = 1/(1 - sigma) - 1 - sigma - sigma^2 - sigma^3``), and with
    ``d sigma / d d = -1/(r_out - r_in) =: -1/D``:
    ``phi' = -G f'/D``, ``phi'' = G f''/D^2``, ``phi''' = -G f'''/D^3``.
    """
    d = float(d)
    r_in = float(r_in)
    r_out = float(r_out)
    G = float(gain)
    if G <= 0.0 or d >= r_out:
        return 0.0, 0.0, 0.0, 0.0
    if d <= r_in:
        return math.inf, math.nan, math.nan, math.nan
    D = r_out - r_in
    s = (r_out - d) / D
    om = 1.0 - s
    f0 = s**4 / om
    f1 = s**3 * (4.0 - 3.0 * s) / om**2
    f2 = 2.0 * s**2 * (6.0 - 8.0 * s + 3.0 * s**2) / om**3
    f3 = 6.0 * s * (4.0 - 6.0 * s + 4.0 * s**2 - s**3) / om**4
    return G * f0, -G * f1 / D, G * f2 / D**2, -G * f3 / D**3


def _obstacle_columns(obstacles: np.ndarray) -> np.ndarray:
    """``(6, N)`` columns ``(p_o, r_in, r_out, G)``; a flat ``(6 N,)`` array is taken
    column-major, one obstacle after the other, as the generated ``qs_vp`` stores it."""
    obs = np.asarray(obstacles, dtype=float)
    if obs.ndim == 1 and obs.size % 6 == 0:
        obs = obs.reshape((6, -1), order="F")
    if obs.ndim != 2 or obs.shape[0] != 6:
        raise ValueError(
            f"obstacles must have shape (6, N), or (6 N,) column-major, got {obs.shape}"
        )
    return obs


def potential(p: np.ndarray, obstacles: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Summed obstacle potential ``phi_o``, its gradient and Hessian at ``p``.

    Parameters
    ----------
    p : ndarray, shape (3,)
        Virtual point position.
    obstacles : ndarray, shape (6, N) or (6 N,)
        Columns ``(p_o (3), r_in, r_out, G)``; flat: column-major (one obstacle after the
        other), as ``qs_vp`` takes them.

    Returns
    -------
    phi : float
        ``sum phi_o``; ``inf`` when inside some ``r_in`` (with a non-zero gain).
    grad : ndarray, shape (3,)
        ``d phi_o / d p`` (transposed), ``sum phi'(d) n``, ``n = (p - p_o)/d``.
    hess : ndarray, shape (3, 3)
        ``H_phi_o(p)`` of (13): ``sum phi'' n n' + (phi'/d)(I - n n')``.
    """
    p = _array(p, "p")
    obs = _obstacle_columns(obstacles)
    phi = 0.0
    grad = np.zeros(3)
    hess = np.zeros((3, 3))
    eye = np.eye(3)
    for j in range(obs.shape[1]):
        po = obs[0:3, j]
        r_in, r_out, G = obs[3, j], obs[4, j], obs[5, j]
        diff = p - po
        d = float(np.sqrt(diff @ diff))
        if G <= 0.0 or d >= r_out:
            continue  # phi_o identically zero here (also avoids 0/0 at d == 0)
        f0, f1, f2, _ = radial_profile(d, r_in, r_out, G)
        phi += f0
        if d <= r_in:
            grad = grad + np.nan
            hess = hess + np.nan
            continue
        n = diff / d
        nn = np.outer(n, n)
        grad = grad + f1 * n
        hess = hess + f2 * nn + (f1 / d) * (eye - nn)
    return phi, grad, hess


def potential_hess_dot(p: np.ndarray, pdot: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """Time derivative of the Hessian along ``pdot``: ``dH/dt`` of (14).

    Parameters
    ----------
    p, pdot : ndarray, shape (3,)
        Position and velocity of the virtual point.
    obstacles : ndarray, shape (6, N) or (6 N,)
        Columns ``(p_o (3), r_in, r_out, G)``; flat: column-major (one obstacle after the
        other), as ``qs_vp`` takes them.

    Returns
    -------
    ndarray, shape (3, 3)
        ``sum_k (d^3 phi_o / dp_i dp_j dp_k) pdot_k``.

    Notes
    -----
    Derived by hand from ``H = phi'' n n' + (phi'/d) P``, ``P = I - n n'``, with
    ``d_dot = n' u =: s`` and ``n_dot = P u / d`` for ``u = pdot``::

        dH/dt = phi''' s n n' + c (P u n' + n u' P) + c s P,   c = (phi'' - phi'/d) / d

    (from ``d/dt (phi'/d) = (phi'' - phi'/d) s / d`` and ``d/dt (n n') = -d/dt P``).
    """
    p = _array(p, "p")
    u = _array(pdot, "pdot")
    obs = _obstacle_columns(obstacles)
    hdot = np.zeros((3, 3))
    eye = np.eye(3)
    for j in range(obs.shape[1]):
        po = obs[0:3, j]
        r_in, r_out, G = obs[3, j], obs[4, j], obs[5, j]
        diff = p - po
        d = float(np.sqrt(diff @ diff))
        if G <= 0.0 or d >= r_out:
            continue
        if d <= r_in:
            hdot = hdot + np.nan
            continue
        _, f1, f2, f3 = radial_profile(d, r_in, r_out, G)
        n = diff / d
        P = eye - np.outer(n, n)
        s = float(n @ u)
        Pu = P @ u
        c = (f2 - f1 / d) / d
        hdot = hdot + f3 * s * np.outer(n, n) + c * (np.outer(Pu, n) + np.outer(n, Pu)) + c * s * P
    return hdot


def vp(
    p: np.ndarray,
    qbar: np.ndarray,
    qbar_dot: np.ndarray,
    qbar_ddot: np.ndarray,
    eta: float,
    obstacles: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
    """Virtual point (11) and its derivatives (13)-(14).

    Parameters
    ----------
    p : ndarray, shape (3,)
        Virtual point position.
    qbar, qbar_dot, qbar_ddot : ndarray, shape (3,)
        Filter output of (12) and its derivatives.
    eta : float
        Velocity scale ``eta > 0`` of (11).
    obstacles : ndarray, shape (6, N) or (6 N,)
        Columns ``(p_o (3), r_in, r_out, G)``; flat: column-major (one obstacle after the
        other), as ``qs_vp`` takes them.

    Returns
    -------
    pdot : ndarray, shape (3,)
        ``eta qbar - grad phi_o`` (11).
    pddot : ndarray, shape (3,)
        ``eta qbar_dot - H pdot`` (13).
    pdddot : ndarray, shape (3,)
        ``eta qbar_ddot - H pddot - (dH/dt) pdot`` (14) (third derivative; the print's
        doubled double dot is a notation slip).
    grad_phi : ndarray, shape (3,)
        Gradient of ``phi_o``.
    phi : float
        ``phi_o``.
    hess : ndarray, shape (3, 3)
        Hessian ``H_phi_o(p)``.
    hess_dot : ndarray, shape (3, 3)
        ``dH/dt`` along ``pdot``.
    """
    eta = float(eta)
    phi, grad, hess = potential(p, obstacles)
    pdot = eta * _array(qbar, "qbar") - grad  # (11)
    pddot = eta * _array(qbar_dot, "qbar_dot") - hess @ pdot  # (13)
    # PAPER ERRATUM (14): the doubled double dot means the third derivative; dH/dt is the
    # third-derivative tensor of phi_o contracted with pdot, derived by hand.
    hess_dot = potential_hess_dot(p, pdot, obstacles)
    pdddot = eta * _array(qbar_ddot, "qbar_ddot") - hess @ pddot - hess_dot @ pdot  # (14)
    return pdot, pddot, pdddot, grad, phi, hess, hess_dot


# ---------------------------------------------------------------------------------------
# (18), (19), PSPM
# ---------------------------------------------------------------------------------------


def haptic(xdot: np.ndarray, grad_phi: np.ndarray, eta: float) -> np.ndarray:
    """Haptic feedback signal (18): ``y = (x_dot + d phi_o / dp) / eta``.

    Parameters
    ----------
    xdot : ndarray, shape (3,)
        UAV velocity.
    grad_phi : ndarray, shape (3,)
        Gradient of the obstacle potential.
    eta : float
        Scale of (11).

    Returns
    -------
    ndarray, shape (3,)
        ``y(t)``.
    """
    return (_array(xdot, "xdot") + _array(grad_phi, "grad_phi")) / float(eta)


def master(
    q: np.ndarray,
    qdot: np.ndarray,
    ybar: np.ndarray,
    B: np.ndarray,
    K1: np.ndarray,
    K: np.ndarray,
) -> np.ndarray:
    """Master PD control (19): ``tau = -B q_dot - K1 q - K (q - ybar)``.

    Parameters
    ----------
    q, qdot : ndarray, shape (3,)
        Master position and velocity.
    ybar : ndarray, shape (3,)
        PSPM-modulated set-position ``ybar(k)``.
    B, K1, K : ndarray, shape (3,)
        Diagonals of the gain matrices of (19).

    Returns
    -------
    ndarray, shape (3,)
        ``tau``.
    """
    q = _array(q, "q")
    return (
        -_array(B, "B") * _array(qdot, "qdot")
        - _array(K1, "K1") * q
        - _array(K, "K") * (q - _array(ybar, "ybar"))
    )


def dmin(B: np.ndarray, q_hi: np.ndarray, q_lo: np.ndarray, T: float) -> float:
    """PSPM dissipation lower bound ``D_min = sum_i b_i (q_hi_i - q_lo_i)^2 / T``.

    Parameters
    ----------
    B : ndarray, shape (3,)
        Diagonal of the master damping ``B`` of (19).
    q_hi, q_lo : ndarray, shape (3,)
        Per-axis max / min of ``q(t)`` over ``[t_k, t_k+1)`` (printed as
        ``q_bar_i(k)`` / ``q_underbar_i(k)``, not the filter output of (12)).
    T : float
        Interval length ``t_k+1 - t_k``.

    Returns
    -------
    float
        ``D_min``; ``0`` when ``T <= 0``.
    """
    # PAPER ERRATUM (PSPM): the print names the per-axis max q_bar_i(k), clashing with the
    # filter output q_bar of (12); it is the maximum of q_i(t) over [t_k, t_k+1).
    dq = _array(q_hi, "q_hi") - _array(q_lo, "q_lo")
    B = _array(B, "B")
    T = float(T)
    if T <= 0.0:
        return 0.0
    return float(np.sum(B * dq * dq) / T)


def _pspm_energy(
    E_prev: float,
    Dmin_prev: float,
    q: np.ndarray,
    ybar: np.ndarray,
    ybar_prev: np.ndarray,
    K: np.ndarray,
) -> float:
    """``E = E_prev + Dmin_prev - DeltaPbar`` with the printed ``DeltaPbar``."""
    a = q - ybar
    c = q - ybar_prev
    dP = 0.5 * float(np.sum(K * a * a)) - 0.5 * float(np.sum(K * c * c))
    return E_prev + Dmin_prev - dP


def pspm(
    E_prev: float,
    Dmin_prev: float,
    q_tk: np.ndarray,
    y_k: np.ndarray,
    ybar_prev: np.ndarray,
    K: np.ndarray,
    E_max: float,
    iterations: int = 200,
) -> tuple[np.ndarray, float, int, float]:
    """Passive set-position modulation: projection of ``y(k)`` and reservoir update.

    Parameters
    ----------
    E_prev : float
        Reservoir ``E(k-1)``.
    Dmin_prev : float
        ``D_min(k-1)`` (see :func:`dmin`).
    q_tk : ndarray, shape (3,)
        Master position ``q(t_k)``.
    y_k : ndarray, shape (3,)
        Received set-position ``y(k)``.
    ybar_prev : ndarray, shape (3,)
        Previous modulated set-position ``ybar(k-1)``.
    K : ndarray, shape (3,)
        Diagonal of the coupling gain ``K`` of (19) (positive, possibly anisotropic).
    E_max : float
        Ceiling ``E_bar`` of the reservoir.
    iterations : int, optional
        Maximum bisection steps on the Lagrange multiplier (stops earlier once the
        bracket cannot shrink in double precision).

    Returns
    -------
    ybar : ndarray, shape (3,)
        ``argmin ||y(k) - ybar||`` s.t. ``E(k) >= 0``.
    E : float
        ``E(k) = E(k-1) + D_min(k-1) - DeltaPbar(k)`` at ``ybar`` (not clipped), after the
        ceiling.
    projected : int
        1 if ``ybar != y(k)`` was needed (projection or degenerate case), else 0.
    discarded : float
        Energy removed by the ceiling, ``max(E - E_max, 0)``.

    Notes
    -----
    With ``DeltaPbar = ||q - ybar||_K^2/2 - ||q - ybar_prev||_K^2/2`` the constraint is
    ``||q - ybar||_K^2 / 2 <= beta := E_prev + D_min_prev + ||q - ybar_prev||_K^2 / 2``: the
    Euclidean projection of ``y`` onto an ellipsoid centred at ``q``.  If ``y`` is feasible
    (``E >= 0`` evaluated by the formula) ``ybar = y``.  If ``beta <= 0`` then
    ``ybar = q``.  Otherwise the KKT conditions ``ybar - y + mu K (ybar - q) = 0`` give
    ``ybar_i - q_i = (y_i - q_i) / (1 + mu K_i)``, and ``mu > 0`` is found by bisection
    (not Newton) so that the formula's ``E`` is zero; the bracket end kept is the one with
    ``E >= 0`` as computed, so the returned ``E`` is non-negative.
    """
    E_prev = float(E_prev)
    Dmin_prev = float(Dmin_prev)
    q = _array(q_tk, "q_tk")
    y = _array(y_k, "y_k")
    yp = _array(ybar_prev, "ybar_prev")
    Kd = _array(K, "K")

    def energy(yb: np.ndarray) -> float:
        return _pspm_energy(E_prev, Dmin_prev, q, yb, yp, Kd)

    c = q - yp
    beta = E_prev + Dmin_prev + 0.5 * float(np.sum(Kd * c * c))
    r = y - q

    def ybar_of(mu: float) -> np.ndarray:
        return q + r / (1.0 + mu * Kd)

    if energy(y) >= 0.0:
        ybar = y.copy()
        projected = 0
    elif beta <= 0.0:
        ybar = q.copy()
        projected = 1
    else:
        # Upper bracket: sum K_i r_i^2 / (1 + mu K_i)^2 <= sum r_i^2 / (mu^2 K_i) = 2 beta.
        hi = math.sqrt(float(np.sum(r * r / Kd)) / (2.0 * beta))
        while energy(ybar_of(hi)) < 0.0:
            hi *= 2.0
        lo = 0.0
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            if mid <= lo or mid >= hi:
                break
            if energy(ybar_of(mid)) >= 0.0:
                hi = mid
            else:
                lo = mid
        ybar = ybar_of(hi)
        projected = 1

    E = energy(ybar)
    discarded = 0.0
    if E > float(E_max):
        discarded = E - float(E_max)
        E = float(E_max)
    return ybar, E, projected, discarded


# ---------------------------------------------------------------------------------------
# Random test data
# ---------------------------------------------------------------------------------------


def quaternion_to_rotation(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``.

    Parameters
    ----------
    quat : ndarray, shape (4,)
        Quaternion, normalised inside.

    Returns
    -------
    ndarray, shape (3, 3)
        Element of SO(3).
    """
    qn = np.asarray(quat, dtype=float)
    w, x, y, z = qn / np.linalg.norm(qn)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniformly random rotation from a random unit quaternion.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.

    Returns
    -------
    ndarray, shape (3, 3)
        Element of SO(3) (Haar-distributed: normalised 4-D Gaussian).
    """
    quat = rng.normal(size=4)
    while np.linalg.norm(quat) < 1e-6:
        quat = rng.normal(size=4)
    return quaternion_to_rotation(quat)


def check_gains(gains: Gains) -> None:
    """Raise ``ValueError`` unless the gains satisfy the paper's conditions.

    Parameters
    ----------
    gains : tuple of float
        ``(m, g, b, k, gamma, alpha, eps)``.

    Raises
    ------
    ValueError
        Naming the failed condition and its numbers, e.g. ``(6)``: ``0 < eps < b/m``.
    """
    m, g, b, k, gamma, alpha, eps = (float(c) for c in gains)
    # g > 0 as in the derived conditions' hypotheses: hover thrust m g must be positive for
    # Theorem 1's lambda >= eps_lambda > 0
    for name, val in (("m", m), ("g", g), ("b", b), ("k", k), ("gamma", gamma), ("alpha", alpha)):
        if not val > 0.0:
            raise ValueError(f"{name} = {val} must be positive")
    if not 0.0 < eps < b / m:
        raise ValueError(f"(6) fails: eps = {eps} is not in (0, b/m = {b / m})")


def random_gains(rng: np.random.Generator, g: float = 9.81) -> Gains:
    """Draw admissible controller gains ``(m, g, b, k, gamma, alpha, eps)``.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    g : float, optional
        Gravity [m/s^2].

    Returns
    -------
    tuple of float
        Positive ``m, b, k, gamma, alpha`` and ``eps`` strictly inside ``(0, b/m)`` (6).
    """
    m = float(rng.uniform(0.3, 2.0))
    b = float(m * rng.uniform(0.5, 5.0))
    k = float(m * rng.uniform(0.5, 10.0))
    gamma = float(rng.uniform(0.5, 10.0))
    alpha = float(rng.uniform(0.5, 10.0))
    eps = float(rng.uniform(0.05, 0.95) * b / m)
    gains = (m, float(g), b, k, gamma, alpha, eps)
    check_gains(gains)
    return gains
