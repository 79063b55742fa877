"""Quasi-static tendon-sheath physics: numba kernels and the closed forms they are tested against.

What is solved
--------------
One joint is a rolling joint (``endoservo.kinematics``) driven by an antagonistic pair of
tendons a and b. Each tendon runs from its motor through a sheath to the joint and is
discretised into ``N`` elastic elements (stiffness ``k_e = N·EA/L``) separated by
``n = N − 1`` interior nodes. Node ``i`` carries the sheath bend ``Δφ = Φ/n`` (uniform bend
Φ, radians) and so, by the capstan law, can hold a tension difference of at most

.. math::  |T_{i-1} - T_i| \\le \\mu\\,\\Delta\\phi\\,(T_{i-1} + T_i)/2 ,

the discrete form of dT/dφ = ±μT (Kaneko 1991; Palli & Melchiorri 2006). The proximal
end of each tendon is displaced by its motor; the distal end is attached to the joint,
whose angle θ changes the wire path by ΔL(θ) (Eq. 1-4). The joint has a backbone
spring ``k_j`` and viscous damping ``c_j``; each node may add viscous drag ``c_n``.

Each 1 kHz step is an incremental, rate-independent friction problem. With the slip
increments δ of all interior nodes and the joint angle stacked into one chain vector
``y = [u^a_1..u^a_n, θ, −u^b_n..−u^b_1]``, the new equilibrium minimises

.. math::  \\tfrac12 δ^T H δ + g^T δ + \\sum_i c_i |δ_i| ,

where ``g`` is the gradient of the elastic energy after the motors moved (tension
differences at the nodes, the net torque at the joint), ``H`` is its tridiagonal Hessian
(joint geometry linearised about the current angle; damping enters as ``c/dt``) and
``c_i`` is the node's capstan capacity evaluated from the tensions at the start of the
step. Its optimality conditions are exactly stick (|force| ≤ capacity, δ = 0) or slip
(force = capacity, opposing the motion) at every node. We solve it with a primal-dual
active-set (semi-smooth Newton) method on the tridiagonal system, warm-started from the
previous step's stick/slip pattern, which converges in one to a few iterations. Block
pivoting is not monotone, though, and it can cycle: on 0.1-0.3 % of the steps of the
``paper`` profile on the reference sine (0-360°), around reversals. Then a coarse
coordinate descent (always convergent for this convex problem) supplies a pattern from
which the active-set method finishes exactly; these steps are counted as fallbacks.

Inertia is neglected: the bench's joint and tendons are light and slow, so the plant is
quasi-static plus damping. A wire cannot push: an element whose stretch would make its
tension negative is slack (zero tension, almost no stiffness). Which elements are slack
is part of the solution. Each step is solved with the slack pattern of its trial state,
then again with the pattern of its result, until the two agree (two solves suffice on
every step of the reference sine; a step whose pattern never settles counts as a
fallback). The trial state alone is often wrong: a release of more wire than an
element's tension holds shortens it in the trial state, and the node behind it then slid
unresisted (on 30 % of the ``paper`` profile's steps at 180° the pattern changed). On the
real bench the releasing tendon does go slack in the largest bends (here from about 270°).

Units: mm, N, rad and s inside the kernels.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Indices into the packed per-plant parameter vector passed to the kernels.
P_K_E = 0  # element stiffness N·EA/L (N/mm)
P_T0 = 1  # pretension (N)
P_MU_DPHI = 2  # μ·Δφ per interior node (-)
P_R = 3  # rolling radius (mm)
P_B = 4  # wire-hole height (mm)
P_D = 5  # wire-hole offset (mm)
P_KJ = 6  # backbone stiffness (N·mm/rad)
P_CJ = 7  # joint damping (N·mm·s/rad)
P_CN = 8  # node viscous drag (N·s/mm)
P_MOTOR_K = 9  # motor deg per mm of wire
P_MOTOR_RES = 10  # motor resolution (deg)
P_MOTOR_TAU = 11  # motor position-loop time constant (s)
P_MOTOR_VMAX = 12  # motor rate limit (deg/s)
P_Q_A0 = 13  # initial motor a position (deg)
P_Q_B0 = 14  # initial motor b position (deg)
N_PARAMS = 15

#: Maximum active-set iterations before the fallback solver is used.
MAX_ACTIVE_SET_ITER = 20
#: Coordinate-descent sweeps and tolerance (mm) of the fallback's first, coarse pass.
POLISH_SWEEPS = 200
POLISH_TOL = 1e-9
#: Active-set iterations allowed from the coarse pass's pattern.
POLISH_ITER = 5
#: Coordinate-descent sweeps of the last-resort fallback (to 1e-13 mm).
FALLBACK_SWEEPS = 2000
#: Stiffness left in a slack element, relative to a taut one (keeps H positive definite).
SLACK_STIFFNESS_RATIO = 1e-6
#: Solves per step at most while the slack pattern settles (see :func:`joint_step`).
MAX_SLACK_ITER = 8
#: Rows of the scratch array of :func:`joint_step`.
WORK_ROWS = 16


@njit(cache=True, fastmath=False)
def joint_geometry(theta: float, r: float, b: float, d: float) -> tuple:
    """ΔL_a, ΔL_b (mm), their first (mm/rad) and second (mm/rad²) derivatives at θ (rad)."""
    h = 0.5 * theta
    s = math.sin(h)
    c = math.cos(h)
    rb = r - b
    dla = 2.0 * r - 2.0 * d * s - 2.0 * rb * c - 2.0 * b
    dlb = 2.0 * r + 2.0 * d * s - 2.0 * rb * c - 2.0 * b
    sa = -d * c + rb * s
    sb = d * c + rb * s
    ca = 0.5 * (d * s + rb * c)
    cb = 0.5 * (-d * s + rb * c)
    return dla, dlb, sa, sb, ca, cb


@njit(cache=True)
def elastic_tensions(
    y: np.ndarray, n: int, x_a: float, x_b: float, dla: float, dlb: float, k_e: float, t0: float,
    ta: np.ndarray, tb: np.ndarray,
) -> None:  # fmt: skip
    """Elastic forces ``T0 + k_e·stretch`` (N) of the elements of both tendons (length n + 1).

    Negative where an element is shortened below its rest length: what the element would
    carry if a wire could push (see :func:`tendon_tensions`).
    """
    m = 2 * n + 1
    ta[0] = t0 + k_e * (x_a - y[0])
    for k in range(1, n):
        ta[k] = t0 + k_e * (y[k - 1] - y[k])
    ta[n] = t0 + k_e * (y[n - 1] + dla)
    tb[0] = t0 + k_e * (x_b + y[m - 1])
    for k in range(1, n):
        tb[k] = t0 + k_e * (y[m - k - 1] - y[m - k])
    tb[n] = t0 + k_e * (dlb - y[n + 1])


@njit(cache=True)
def tendon_tensions(
    y: np.ndarray, n: int, x_a: float, x_b: float, dla: float, dlb: float, k_e: float, t0: float,
    ta: np.ndarray, tb: np.ndarray,
) -> None:  # fmt: skip
    """Element tensions (N) of both tendons, written into ``ta`` and ``tb`` (length n + 1).

    A wire cannot push: an element shortened below its rest length is slack (T = 0).
    """
    elastic_tensions(y, n, x_a, x_b, dla, dlb, k_e, t0, ta, tb)
    for k in range(n + 1):
        ta[k] = max(ta[k], 0.0)
        tb[k] = max(tb[k], 0.0)


@njit(cache=True)
def _thomas(diag: np.ndarray, off: np.ndarray, rhs: np.ndarray, cp: np.ndarray, x: np.ndarray):
    """Solve a symmetric tridiagonal system in place of ``x`` (``cp`` is scratch)."""
    m = diag.shape[0]
    denom = diag[0]
    cp[0] = off[0] / denom if m > 1 else 0.0
    x[0] = rhs[0] / denom
    for i in range(1, m):
        denom = diag[i] - off[i - 1] * cp[i - 1]
        if i < m - 1:
            cp[i] = off[i] / denom
        x[i] = (rhs[i] - off[i - 1] * x[i - 1]) / denom
    for i in range(m - 2, -1, -1):
        x[i] -= cp[i] * x[i + 1]


@njit(cache=True)
def _active_set(
    diag: np.ndarray, off: np.ndarray, g: np.ndarray, cap: np.ndarray, frictional: np.ndarray,
    slip: np.ndarray, delta: np.ndarray, scratch: np.ndarray, max_iter: int,
) -> int:  # fmt: skip
    """Primal-dual active-set iterations from the pattern ``slip``; iterations or −1."""
    m = diag.shape[0]
    d_eff = scratch[0]
    o_eff = scratch[1]
    rhs = scratch[2]
    cp = scratch[3]
    tol = 1e-12
    for it in range(max_iter):
        for i in range(m):
            free = (not frictional[i]) or slip[i] != 0
            if free:
                d_eff[i] = diag[i]
                rhs[i] = -g[i] - (slip[i] * cap[i] if frictional[i] else 0.0)
            else:
                d_eff[i] = 1.0
                rhs[i] = 0.0
        for i in range(m - 1):
            fi = (not frictional[i]) or slip[i] != 0
            fj = (not frictional[i + 1]) or slip[i + 1] != 0
            o_eff[i] = off[i] if (fi and fj) else 0.0
        _thomas(d_eff, o_eff, rhs, cp, delta)
        changed = False
        for i in range(m):
            if not frictional[i]:
                continue
            if slip[i] != 0:
                lam = slip[i] * cap[i]
            else:
                hd = diag[i] * delta[i]
                if i > 0:
                    hd += off[i - 1] * delta[i - 1]
                if i < m - 1:
                    hd += off[i] * delta[i + 1]
                lam = -(hd + g[i])
            v = lam + diag[i] * delta[i]
            new = 0
            if v > cap[i] + tol:
                new = 1
            elif v < -cap[i] - tol:
                new = -1
            if new != slip[i]:
                changed = True
                slip[i] = new
        if not changed:
            return it + 1
    return -1


@njit(cache=True)
def _coordinate_descent(
    diag: np.ndarray, off: np.ndarray, g: np.ndarray, cap: np.ndarray, frictional: np.ndarray,
    delta: np.ndarray, sweeps: int, tol: float,
) -> None:  # fmt: skip
    """Cyclic coordinate descent with soft thresholding from δ = 0 (convex: it converges)."""
    m = diag.shape[0]
    for i in range(m):
        delta[i] = 0.0
    for _ in range(sweeps):
        biggest = 0.0
        for i in range(m):
            r = -g[i]
            if i > 0:
                r -= off[i - 1] * delta[i - 1]
            if i < m - 1:
                r -= off[i] * delta[i + 1]
            if frictional[i]:
                if r > cap[i]:
                    new = (r - cap[i]) / diag[i]
                elif r < -cap[i]:
                    new = (r + cap[i]) / diag[i]
                else:
                    new = 0.0
            else:
                new = r / diag[i]
            biggest = max(biggest, abs(new - delta[i]))
            delta[i] = new
        if biggest < tol:
            break


@njit(cache=True)
def solve_friction_qp(
    diag: np.ndarray, off: np.ndarray, g: np.ndarray, cap: np.ndarray, frictional: np.ndarray,
    slip: np.ndarray, delta: np.ndarray, scratch: np.ndarray,
) -> int:  # fmt: skip
    """Minimise ½δᵀHδ + gᵀδ + Σ cap_i|δ_i| for a tridiagonal SPD ``H``.

    The active-set method is tried first, from the given pattern. It can cycle (block
    pivoting is not monotone here); then coordinate descent is run to a coarse tolerance
    and its stick/slip pattern restarts the active-set method, which then finishes exactly
    in one or two iterations. Only if that fails too does coordinate descent run to full
    precision.

    Parameters
    ----------
    diag, off
        Diagonal (M,) and off-diagonal (M − 1,) of H.
    g
        Gradient at δ = 0 (M,).
    cap
        Friction capacity per node (M,), ≥ 0; ignored where ``frictional`` is False.
    frictional
        Boolean mask (M,): nodes with Coulomb friction. Others are always free.
    slip
        int8 (M,), in/out: the stick (0) / slip (±1) pattern; the initial guess on entry.
    delta
        Output (M,): the minimiser.
    scratch
        Work array of shape (4, M).

    Returns
    -------
    int
        Active-set iterations used, or −1 if coordinate descent was needed.
    """
    it = _active_set(diag, off, g, cap, frictional, slip, delta, scratch, MAX_ACTIVE_SET_ITER)
    if it > 0:
        return it
    m = diag.shape[0]
    _coordinate_descent(diag, off, g, cap, frictional, delta, POLISH_SWEEPS, POLISH_TOL)
    for i in range(m):
        slip[i] = 1 if delta[i] > 0.0 else (-1 if delta[i] < 0.0 else 0)
    if _active_set(diag, off, g, cap, frictional, slip, delta, scratch, POLISH_ITER) > 0:
        return -1
    _coordinate_descent(diag, off, g, cap, frictional, delta, FALLBACK_SWEEPS, 1e-13)
    for i in range(m):
        slip[i] = 1 if delta[i] > 0.0 else (-1 if delta[i] < 0.0 else 0)
    return -1


@njit(cache=True)
def joint_step(
    y: np.ndarray, slip: np.ndarray, x_a_old: float, x_b_old: float, x_a: float, x_b: float,
    n: int, p: np.ndarray, dt: float, work: np.ndarray, frictional: np.ndarray,
) -> int:  # fmt: skip
    """Advance one joint by one step: the tendons move from ``x_*_old`` to ``x_*`` (mm pulled in).

    ``y`` (2n+1,) and ``slip`` (int8, 2n+1) are updated in place. ``work`` is scratch of
    shape (WORK_ROWS, 2n+1). Returns the solver's iteration count (−1: a fallback was used).

    Which elements are slack is part of the solution: the step is solved with the pattern
    of the trial state, and re-solved with the pattern of its result until the two agree
    (at most :data:`MAX_SLACK_ITER` solves), so that no element ends the step carrying a
    force its pattern did not allow.
    """
    m = 2 * n + 1
    k_e = p[P_K_E]
    t0 = p[P_T0]
    mu_dphi = p[P_MU_DPHI]
    r = p[P_R]
    b = p[P_B]
    d = p[P_D]
    k_j = p[P_KJ]
    c_j = p[P_CJ]
    c_n = p[P_CN]
    ta = work[0, : n + 1]
    tb = work[1, : n + 1]
    diag = work[2, :m]
    off = work[3, : m - 1]
    g = work[4, :m]
    cap = work[5, :m]
    delta = work[6, :m]
    scratch = work[7:11, :m]
    ka = work[11, : n + 1]
    kb = work[12, : n + 1]
    ea = work[13, : n + 1]
    eb = work[14, : n + 1]
    y_new = work[15, :m]
    theta = y[n]
    dla, dlb, sa, sb, ca, cb = joint_geometry(theta, r, b, d)
    # Capacities from the tensions at the start of the step (explicit capstan).
    tendon_tensions(y, n, x_a_old, x_b_old, dla, dlb, k_e, t0, ta, tb)
    for i in range(1, n + 1):
        cap[i - 1] = mu_dphi * max(0.5 * (ta[i - 1] + ta[i]), 0.0)
        cap[m - i] = mu_dphi * max(0.5 * (tb[i - 1] + tb[i]), 0.0)
    cap[n] = 0.0
    # Elastic forces after the motors moved (trial state: every node stuck, joint fixed);
    # the first slack pattern is the trial state's.
    elastic_tensions(y, n, x_a, x_b, dla, dlb, k_e, t0, ea, eb)
    for k in range(n + 1):
        ka[k] = k_e if ea[k] > 0.0 else SLACK_STIFFNESS_RATIO * k_e
        kb[k] = k_e if eb[k] > 0.0 else SLACK_STIFFNESS_RATIO * k_e
    node_damp = c_n / dt
    iterations = 0
    fallback = False
    for _ in range(MAX_SLACK_ITER):
        # A taut element carries its elastic force, a slack one none, and (almost) no
        # stiffness: the energy of this pattern is exactly quadratic in the step.
        for k in range(n + 1):
            ta[k] = ea[k] if ka[k] == k_e else 0.0
            tb[k] = eb[k] if kb[k] == k_e else 0.0
        for i in range(1, n + 1):
            g[i - 1] = ta[i] - ta[i - 1]
            g[m - i] = tb[i - 1] - tb[i]
        g[n] = ta[n] * sa + tb[n] * sb + k_j * theta
        for i in range(1, n + 1):
            diag[i - 1] = ka[i - 1] + ka[i] + node_damp
            diag[m - i] = kb[i - 1] + kb[i] + node_damp
        for k in range(1, n):
            off[k - 1] = -ka[k]
            off[m - k - 1] = -kb[k]
        diag[n] = (
            ka[n] * sa * sa + kb[n] * sb * sb + max(ta[n] * ca + tb[n] * cb, 0.0) + k_j + c_j / dt
        )
        off[n - 1] = ka[n] * sa
        off[n] = -kb[n] * sb
        it = solve_friction_qp(diag, off, g, cap, frictional, slip, delta, scratch)
        if it < 0:
            fallback = True
        else:
            iterations += it
        # The elastic forces at the result, with the joint geometry linearised as in H.
        for i in range(m):
            y_new[i] = y[i] + delta[i]
        dtheta = delta[n]
        elastic_tensions(y_new, n, x_a, x_b, dla + sa * dtheta, dlb + sb * dtheta, k_e, t0,
                         ta, tb)  # fmt: skip
        consistent = True
        for k in range(n + 1):
            if (ta[k] > 0.0) != (ka[k] == k_e) or (tb[k] > 0.0) != (kb[k] == k_e):
                consistent = False
            ka[k] = k_e if ta[k] > 0.0 else SLACK_STIFFNESS_RATIO * k_e
            kb[k] = k_e if tb[k] > 0.0 else SLACK_STIFFNESS_RATIO * k_e
        if consistent:
            break
    else:
        fallback = True  # the slack pattern did not settle: keep the last solve
    for i in range(m):
        y[i] += delta[i]
    return -1 if fallback else iterations


@njit(cache=True)
def motor_step(q: float, q_cmd: float, dt: float, p: np.ndarray) -> float:
    """One step of a position servo (deg): quantised command, first-order loop, rate limit."""
    res = p[P_MOTOR_RES]
    target = round(q_cmd / res) * res if res > 0.0 else q_cmd
    alpha = 1.0 - math.exp(-dt / p[P_MOTOR_TAU]) if p[P_MOTOR_TAU] > 0.0 else 1.0
    dq = alpha * (target - q)
    vmax_step = p[P_MOTOR_VMAX] * dt
    if dq > vmax_step:
        dq = vmax_step
    elif dq < -vmax_step:
        dq = -vmax_step
    return q + dq


@njit(cache=True)
def plant_step(
    y: np.ndarray, slip: np.ndarray, q: np.ndarray, q_cmd: np.ndarray, n: int, p: np.ndarray,
    dt: float, work: np.ndarray, frictional: np.ndarray, stats: np.ndarray,
) -> None:  # fmt: skip
    """Advance all joints one step.

    Parameters
    ----------
    y, slip
        (J, 2n+1) chain state and stick/slip pattern per joint, updated in place.
    q
        (J, 2) motor positions (deg), updated in place.
    q_cmd
        (J, 2) motor commands (deg).
    stats
        (3,) running diagnostics: [steps, solver iterations, fallbacks].
    """
    k = p[P_MOTOR_K]
    for j in range(y.shape[0]):
        xa_old = (q[j, 0] - p[P_Q_A0]) / k
        xb_old = (q[j, 1] - p[P_Q_B0]) / k
        q[j, 0] = motor_step(q[j, 0], q_cmd[j, 0], dt, p)
        q[j, 1] = motor_step(q[j, 1], q_cmd[j, 1], dt, p)
        xa = (q[j, 0] - p[P_Q_A0]) / k
        xb = (q[j, 1] - p[P_Q_B0]) / k
        it = joint_step(y[j], slip[j], xa_old, xb_old, xa, xb, n, p, dt, work, frictional)
        stats[0] += 1.0
        if it < 0:
            stats[2] += 1.0
        else:
            stats[1] += it


@njit(cache=True)
def plant_simulate(
    y: np.ndarray, slip: np.ndarray, q: np.ndarray, q_cmd_traj: np.ndarray, n: int,
    p: np.ndarray, dt: float, work: np.ndarray, frictional: np.ndarray, stats: np.ndarray,
    theta_out: np.ndarray, tension_out: np.ndarray, q_out: np.ndarray,
) -> None:  # fmt: skip
    """Run ``plant_step`` over a trajectory of motor commands ``q_cmd_traj`` (T, J, 2).

    Writes the joint angles (T, J) in rad, the motor-side tensions (T, J, 2) in N and the
    motor positions (T, J, 2) in deg after each step.
    """
    ta = np.empty(n + 1)
    tb = np.empty(n + 1)
    k = p[P_MOTOR_K]
    for t in range(q_cmd_traj.shape[0]):
        plant_step(y, slip, q, q_cmd_traj[t], n, p, dt, work, frictional, stats)
        for j in range(y.shape[0]):
            theta_out[t, j] = y[j, n]
            dla, dlb, _, _, _, _ = joint_geometry(y[j, n], p[P_R], p[P_B], p[P_D])
            xa = (q[j, 0] - p[P_Q_A0]) / k
            xb = (q[j, 1] - p[P_Q_B0]) / k
            tendon_tensions(y[j], n, xa, xb, dla, dlb, p[P_K_E], p[P_T0], ta, tb)
            tension_out[t, j, 0] = ta[0]
            tension_out[t, j, 1] = tb[0]
            q_out[t, j, 0] = q[j, 0]
            q_out[t, j, 1] = q[j, 1]


# --------------------------------------------------------------------------------------
# Closed forms (pure NumPy): what the kernels are tested against.
# --------------------------------------------------------------------------------------


def capstan_transmission(mu: float, bend_rad: float) -> float:
    """Full-slip tension transmission T_out/T_in = e^(−μΦ) of a tendon pulled through a bend."""
    return math.exp(-mu * bend_rad)


def discrete_capstan_transmission(mu: float, bend_rad: float, n_nodes: int) -> float:
    """The same ratio for the discretised tendon: ((1 − c/2)/(1 + c/2))^n with c = μΦ/n.

    It equals e^(−μΦ) up to a relative error of about n·c³/12. From c = 2 on, one node's
    friction can hold the whole mean tension, so the tendon beyond it goes slack and the
    ratio is 0 (the formula would turn negative): the discretisation is then too coarse
    to stand for the continuous capstan, and more elements are needed.
    """
    c = mu * bend_rad / n_nodes
    if c >= 2.0:
        return 0.0
    return ((1.0 - 0.5 * c) / (1.0 + 0.5 * c)) ** n_nodes


def dead_zone_wire_mm(
    tension_out_n: float, mu: float, bend_rad: float, length_mm: float, ea_n: float
) -> float:
    """Dead zone, in wire displacement at the motor, after a reversal from full-slip pulling.

    Derivation (uniform bend Φ over length L, arc coordinate s ∈ [0, L], φ(s) = Φs/L).
    While the tendon is pulled in full slip its tension falls from the motor towards the
    load at the capstan rate, T(s) = T_out·e^{μΦ(1 − s/L)}, with T_out the tension at the
    distal end. After the motor reverses, the distal end does not move (the load's
    tension is held by friction) until the slip front, advancing from the motor, reaches
    it. At that instant the whole tendon slips the other way, with the tension now
    *rising* towards the load, T'(s) = T_out·e^{−μΦ(1 − s/L)}, and the same T_out at the
    distal end. The motor has released the difference in elastic stretch,

    .. math::

        Δx = \\frac{1}{EA}\\int_0^L (T - T')\\,ds
           = \\frac{T_{out} L}{EA}\\int_0^1 2\\sinh(μΦ(1-ξ))\\,dξ
           = \\frac{2 T_{out} L}{EA}\\,\\frac{\\cosh(μΦ) - 1}{μΦ} ,

    which tends to T_out·L·μΦ/EA for small μΦ and to 0 as μ → 0 (no hysteresis).

    Parameters
    ----------
    tension_out_n
        Distal tension at the reversal (N).
    mu
        Friction coefficient (-).
    bend_rad
        Total bend Φ (rad).
    length_mm
        Tendon length L in the sheath (mm).
    ea_n
        Axial stiffness EA (N).

    Returns
    -------
    float
        The dead zone Δx (mm of wire).
    """
    x = mu * bend_rad
    if x == 0.0:
        return 0.0
    return 2.0 * tension_out_n * length_mm / ea_n * (math.cosh(x) - 1.0) / x


def antagonistic_backlash_deg(
    pretension_n: float, mu: float, bend_rad: float, compliance_mm_per_n: float, arm_mm: float
) -> float:
    """Half-width ε (deg) of the steady loop of a frictional antagonistic pair, small angles.

    With no backbone stiffness, both tendons in full slip carry the same distal tension
    T*; pulling raises the mean tension of one to T*·(e^x − 1)/x and the other falls to
    T*·(1 − e^{−x})/x (x = μΦ). Equal and opposite stretches ±d·ε then give
    T* = T0·x/sinh(x) and ε = (L·T0 / (EA·d))·tanh(x/2). The loop is a backlash of width
    2ε in θ_d, and the dead zone after a reversal is the same 2ε.
    """
    return math.degrees(
        compliance_mm_per_n * pretension_n / arm_mm * math.tanh(0.5 * mu * bend_rad)
    )
