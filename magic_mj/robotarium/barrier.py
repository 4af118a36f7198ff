"""A control-barrier-function safety filter: the Robotarium's unicycle barrier certificate.

This computes what `rps.utilities.barrier_certificates.create_unicycle_barrier_certificate_with_
boundary` (Robotarium Python simulator V1: the registry's 0.0.0 and a36625d) computes, on wheel speeds, the
certificate the barrier policies here were trained with (V2's `create_uni_barrier_certificate_with_
boundary` solves the same QP with safety_radius 0.07 m and its velocity polygon out of reach):

1. wheels [n, 2] -> unicycle (v, w) -> the single-integrator velocity of a point `projection_
   distance` ahead of each robot (`create_uni_to_si_dynamics`): u = [c v - d s w, s v + d c w];
2. each u is scaled down to at most `magnitude_limit` m/s (as the certificate does before its QP);
3. the QP  min ||u' - u||^2  s.t. for every pair i < j, with e = p_i - p_j and
   h = |e|^2 - R^2 (R = safety_radius + projection_distance):  -2 e.u'_i + 2 e.u'_j <= gain h^3,
   and for every robot and wall (boundary [x0, x1, y0, y1]):  +-u'_x <= 0.4 gain (x1 - R/2 -+ x)^3 ...;
4. back to unicycle (`create_si_to_uni_mapping`: v = c ux + s uy, w = (-s ux + c uy) / d, w clipped
   to +-angular_limit) and to wheel speeds.

The Robotarium solves the QP with CVXOPT (`reltol = feastol = 1e-2`, 50 iterations). Here it is
solved by accelerated projected gradient ascent on its dual (FISTA with restarts) for a fixed
number of iterations, with the constraints' rows normalised, so that the same code runs under
`jax.jit` (training and evaluation in magic_mj) and in numpy (the exported experiment), with the
same result. Constraint rows of coincident robots (e = 0) are dropped, so the solution is always
finite. The module imports numpy only: it is copied into every exported Robotarium experiment.
All functions take the array module `xp` (numpy or jax.numpy) and a loop `fori(n, body, init)`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

BOUNDARY = (-1.6, 1.6, -1.0, 1.0)
"""m, [x_min, x_max, y_min, y_max], `boundary_points` of the certificate (the Robotarium arena)."""


@dataclasses.dataclass(frozen=True)
class BarrierConfig:
    """Parameters of the certificate; defaults are `create_unicycle_barrier_certificate_with_
    boundary`'s (simulator V1, 0.0.0), what the policies were trained with."""

    barrier_gain: float = 100.0
    """1/(m^4 s), gain of the cubic class-K term gain * h^3."""
    safety_radius: float = 0.12
    """m, distance the projected points keep on top of 2 x projection_distance (the certificate
    asserts >= 0.12, the robot's size)."""
    projection_distance: float = 0.05
    """m, how far ahead of the axle centre the controlled point sits."""
    magnitude_limit: float = 0.2
    """m/s, cap on the projected point's speed before the QP."""
    angular_limit: float = math.pi
    """rad/s, cap on the turn rate the mapping back to the unicycle gives."""
    boundary: tuple[float, float, float, float] = BOUNDARY
    iterations: int = 100
    """Dual ascent iterations of the QP solver (100 agree with CVXOPT at tight tolerances to within
    1e-5 m/s on clustered random configurations of 2-6 robots)."""
    wheel_radius: float = 0.016
    """m, for the wheel <-> unicycle conversion."""
    axle_length: float = 0.105
    """m, for the wheel <-> unicycle conversion."""

    def validate(self) -> None:
        if not self.safety_radius >= 0.12:
            raise ValueError(
                f"barrier safety_radius must be >= 0.12 m (the robot's size), got {self.safety_radius}"
            )
        for name in (
            "barrier_gain",
            "projection_distance",
            "magnitude_limit",
            "angular_limit",
            "wheel_radius",
            "axle_length",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"barrier {name} must be positive, got {getattr(self, name)}")
        if self.iterations < 1:
            raise ValueError(f"barrier iterations must be >= 1, got {self.iterations}")
        x0, x1, y0, y1 = self.boundary
        if not (x0 < x1 and y0 < y1):
            raise ValueError(f"barrier boundary must be [x_min, x_max, y_min, y_max], got {self.boundary}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["boundary"] = list(self.boundary)
        return d


def numpy_loop(n, body, init):
    """`fori` for numpy: body(i, carry) -> carry, n times."""
    carry = init
    for i in range(n):
        carry = body(i, carry)
    return carry


def constraints(xp, cfg: BarrierConfig, points, n: int, fixed=None, u_fixed=None):
    """(A [m, 2n], b [m]) of the single-integrator certificate at the projected `points` [n, 2];
    rows normalised to unit length (rows of coincident robots are zero, with b = 0).

    fixed: optional [n] bool (numpy, static), robots whose velocities `u_fixed` [n, 2] are given:
    their terms move to the right-hand side and their columns are zero, so the other robots take
    the whole of each constraint they share with one (rows among fixed robots only are dropped)."""
    big_r = cfg.safety_radius + cfg.projection_distance
    gain = cfg.barrier_gain
    rows, rhs = [], []
    if n > 1:
        ii, jj = np.triu_indices(n, 1)
        e = points[ii] - points[jj]  # [p, 2]
        h = xp.sum(e * e, axis=1) - big_r**2
        sel_i = np.eye(n)[ii]  # [p, n] static selectors: the pair's robots
        sel_j = np.eye(n)[jj]
        a_pair = (-2.0 * e[:, None, :] * sel_i[:, :, None] + 2.0 * e[:, None, :] * sel_j[:, :, None]).reshape(
            -1, 2 * n
        )
        rows.append(a_pair)
        rhs.append(gain * h**3)
    x0, x1, y0, y1 = cfg.boundary
    eye = np.eye(n)
    zeros = np.zeros((n, n))
    for axis_rows, dist in (
        ((zeros, eye), y1 - big_r / 2 - points[:, 1]),
        ((zeros, -eye), -y0 - big_r / 2 + points[:, 1]),
        ((eye, zeros), x1 - big_r / 2 - points[:, 0]),
        ((-eye, zeros), -x0 - big_r / 2 + points[:, 0]),
    ):
        ax, ay = axis_rows
        rows.append(np.stack([ax, ay], axis=-1).reshape(n, 2 * n))
        rhs.append(0.4 * gain * dist**3)
    a = xp.concatenate([xp.asarray(r) for r in rows], axis=0)
    b = xp.concatenate(rhs, axis=0)
    if fixed is not None and np.any(fixed):
        cols = np.repeat(np.asarray(fixed, bool), 2)
        b = b - a[:, cols] @ u_fixed.reshape(-1)[cols]
        # A row left with no free robot (a pair of fixed robots, a fixed robot's walls) is now zero,
        # and the normalisation below drops it (scale 0 for a and b alike).
        a = a * xp.asarray((~cols).astype(float))[None, :]
    norm = xp.sqrt(xp.sum(a * a, axis=1))
    ok = norm > 1e-9
    scale = xp.where(ok, 1.0 / xp.where(ok, norm, 1.0), 0.0)
    return a * scale[:, None], b * scale


def solve_qp(xp, fori, a, b, u_hat, iterations: int):
    """argmin ||u - u_hat||^2 s.t. a u <= b, by FISTA on the dual (with adaptive restart).

    a: [m, k] (unit rows), b: [m], u_hat: [k] -> u [k]. The dual of the QP is
    max_{l >= 0} -1/4 l'Ql + l'(a u_hat - b), Q = a a', and u = u_hat - a'l/2.
    """
    r = a @ u_hat - b
    if xp is np and not np.any(r > 0):
        # u_hat is feasible, so it is the solution; the iterations below would return it exactly
        # (the dual starts at 0 and its gradient -r keeps it there). numpy only: under jit the
        # shapes and the work are fixed.
        return u_hat
    q = a @ a.T
    # Lipschitz constant of the dual gradient, Q/2, from power iterations (+10% margin), started
    # from a fixed pseudo-random vector (a constant one can be orthogonal to the top eigenvector).
    m = q.shape[0]
    v = xp.asarray(np.cos(1.0 + 2.399963 * np.arange(m)) + 1.5) / math.sqrt(m)

    def power(_, v):
        w = q @ v
        return w / xp.maximum(xp.sqrt(xp.sum(w * w)), 1e-12)

    v = fori(20, power, v)
    lip = 0.5 * 1.1 * xp.maximum(v @ (q @ v), 1e-6)
    step = 1.0 / lip
    if xp is np:
        return _solve_qp_numpy(a, q, r, u_hat, step, iterations)

    def body(_, carry):
        lam, y, t = carry
        grad = r - 0.5 * (q @ y)
        lam_new = xp.maximum(y + step * grad, 0.0)
        t_new = 0.5 * (1.0 + xp.sqrt(1.0 + 4.0 * t * t))
        # Restart the momentum when it points against the gradient (O'Donoghue & Candes 2015).
        restart = xp.sum((lam_new - lam) * grad) < 0.0
        t_new = xp.where(restart, 1.0, t_new)
        y_new = lam_new + xp.where(restart, 0.0, (t - 1.0) / t_new) * (lam_new - lam)
        return lam_new, y_new, t_new

    lam0 = xp.zeros(q.shape[0])
    lam, _, _ = fori(iterations, body, (lam0, lam0, xp.ones(())))
    u = u_hat - 0.5 * (a.T @ lam)
    return xp.where(xp.isfinite(u), u, u_hat)


def _solve_qp_numpy(a, q, r, u_hat, step, iterations: int):
    """`solve_qp`'s iterations in numpy with Python scalars for the momentum: the same arithmetic
    in the same order (the same result to the bit), without the 0-d array overhead per iteration."""
    lam = np.zeros(q.shape[0])
    y, t = lam, 1.0
    for _ in range(iterations):
        grad = r - 0.5 * (q @ y)
        lam_new = np.maximum(y + step * grad, 0.0)
        t_new = float(0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t)))
        if np.sum((lam_new - lam) * grad) < 0.0:  # restart
            y, t = lam_new + 0.0 * (lam_new - lam), 1.0
        else:
            y, t = lam_new + ((t - 1.0) / t_new) * (lam_new - lam), t_new
        lam = lam_new
    u = u_hat - 0.5 * (a.T @ lam)
    return np.where(np.isfinite(u), u, u_hat)


def filter_unicycle(xp, fori, cfg: BarrierConfig, poses, dxu, fixed=None):
    """The certificate on unicycle commands: poses [n, 3] (x, y, yaw), dxu [n, 2] (v [m/s],
    w [rad/s]) -> safe dxu [n, 2]. fixed: optional [n] bool (numpy), robots whose commands are
    taken as given (returned unchanged): the others yield to them alone (`constraints`)."""
    n = poses.shape[0]
    d = cfg.projection_distance
    c, s = xp.cos(poses[:, 2]), xp.sin(poses[:, 2])
    points = poses[:, :2] + d * xp.stack([c, s], axis=1)
    v, w = dxu[:, 0], dxu[:, 1]
    dxi = xp.stack([c * v - d * s * w, s * v + d * c * w], axis=1)
    norm = xp.sqrt(xp.sum(dxi * dxi, axis=1))
    u_given = dxi
    dxi = (
        dxi
        * xp.where(norm > cfg.magnitude_limit, cfg.magnitude_limit / xp.maximum(norm, 1e-12), 1.0)[:, None]
    )
    a, b = constraints(xp, cfg, points, n, fixed, u_given)
    u = solve_qp(xp, fori, a, b, dxi.reshape(-1), cfg.iterations).reshape(n, 2)
    v_new = c * u[:, 0] + s * u[:, 1]
    w_new = xp.clip((-s * u[:, 0] + c * u[:, 1]) / d, -cfg.angular_limit, cfg.angular_limit)
    out = xp.stack([v_new, w_new], axis=1)
    if fixed is not None:
        out = xp.where(xp.asarray(np.asarray(fixed, bool))[:, None], dxu, out)
    return out


def filter_wheels(xp, fori, cfg: BarrierConfig, poses, wheels, fixed=None):
    """The certificate on wheel speeds: wheels [n, 2] (left, right) rad/s -> safe wheels [n, 2]
    (fixed: as `filter_unicycle`; those robots' wheels come back as given)."""
    r, length = cfg.wheel_radius, cfg.axle_length
    left, right = wheels[:, 0], wheels[:, 1]
    dxu = xp.stack([r * (left + right) / 2, r * (right - left) / length], axis=1)
    safe = filter_unicycle(xp, fori, cfg, poses, dxu, fixed)
    v, w = safe[:, 0], safe[:, 1]
    out = xp.stack([(2 * v - length * w) / (2 * r), (2 * v + length * w) / (2 * r)], axis=1)
    if fixed is not None:
        out = xp.where(xp.asarray(np.asarray(fixed, bool))[:, None], wheels, out)
    return out
