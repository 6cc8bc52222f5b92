"""Trajectory generation and tracking for the quadrotor (no Drake).

Reference: a sequence of straight legs between waypoints, each a quintic in time that
starts from the given position, velocity and acceleration and stops at the next waypoint
with zero velocity and acceleration (so the vehicle stops at every corner of a checked
path and holds at each view).  Leg durations respect the speed and acceleration limits.
Yaw and gimbal pitch follow the same time scaling.  A new plan starts from the current
reference state, so switching plans causes no jump.

Tracking: a geometric controller on SE(3) (Lee, Leok and McClamroch, CDC 2010) with the
reference's acceleration as feed-forward (differential flatness), mapped to rotor thrusts
through the rotor mixer and clipped to the thrust limits.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from gainfield.vehicle import (GRAVITY, QuadrotorConfig, angular_velocity_body,
                               rpy_to_rotation)


@dataclasses.dataclass
class TrackerConfig:
    max_speed: float = 1.0        # m/s
    max_acceleration: float = 1.0  # m/s^2
    max_yaw_rate: float = 1.0     # rad/s
    hold_time: float = 0.6        # s, hold at each view before moving on


@dataclasses.dataclass
class Waypoint:
    """A point to stop at.  ``view`` marks a capture view (held for ``hold_time``)."""

    position: np.ndarray
    yaw: float
    pitch: float = 0.0
    view: bool = False


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _quintic(p0, v0, a0, p1, T):
    """Coefficients c (6, d) of p(t) = sum c_k t^k from (p0, v0, a0) to (p1, 0, 0) in T."""
    p0, v0, a0, p1 = (np.atleast_1d(np.asarray(x, float)) for x in (p0, v0, a0, p1))
    T2, T3, T4, T5 = T**2, T**3, T**4, T**5
    c0, c1, c2 = p0, v0, 0.5 * a0
    dp = p1 - (c0 + c1 * T + c2 * T2)
    dv = -(c1 + 2 * c2 * T)
    da = -(2 * c2)
    A = np.array([[T3, T4, T5], [3 * T2, 4 * T3, 5 * T4], [6 * T, 12 * T2, 20 * T3]])
    rhs = np.stack([dp, dv, da])
    c345 = np.linalg.solve(A, rhs)
    return np.vstack([c0, c1, c2, c345])


def _eval_poly(c, t):
    """Position, velocity, acceleration of polynomial coefficients c (6, d) at t."""
    powers = np.array([t**k for k in range(6)])
    d1 = np.array([k * t ** (k - 1) if k >= 1 else 0.0 for k in range(6)])
    d2 = np.array([k * (k - 1) * t ** (k - 2) if k >= 2 else 0.0 for k in range(6)])
    return powers @ c, d1 @ c, d2 @ c


@dataclasses.dataclass
class _Segment:
    t0: float
    T: float
    coeffs: np.ndarray      # (6, 5): x, y, z, yaw (unwrapped), pitch
    hold_until: float       # end of the hold after the leg (t0 + T + hold)
    waypoint_index: int


class ReferenceTrajectory:
    """A piecewise-quintic reference through waypoints, from a start state at ``t0``.

    ``sample(t)`` returns (p, v, a, yaw, yaw_rate, pitch) at simulated time t.

    Immutable once built (nothing assigns to it after ``__init__``), so a copy may share
    it: ``copy.deepcopy`` returns the same object.  The tracker keeps its current leg in
    abstract state, which Drake deep-copies at every 50 Hz update; the leg changes only
    when a leg ends, and sharing it makes the copy cost nothing.
    """

    def __deepcopy__(self, memo):
        return self

    def __copy__(self):
        return self

    def __init__(self, t0: float, p0, v0, a0, yaw0: float, pitch0: float,
                 waypoints: list[Waypoint], limits: TrackerConfig):
        self.t0 = t0
        self.waypoints = list(waypoints)
        self.limits = limits
        self.segments: list[_Segment] = []
        t = t0
        p, v, a = (np.asarray(x, float) for x in (p0, v0, a0))
        yaw, pitch = yaw0, pitch0
        yaw_rate = 0.0
        for k, w in enumerate(self.waypoints):
            target_yaw = yaw + _wrap(w.yaw - yaw)
            L = float(np.linalg.norm(np.asarray(w.position) - p))
            dyaw = abs(target_yaw - yaw)
            speed0 = float(np.linalg.norm(v))
            T = max(1.875 * L / limits.max_speed,
                    math.sqrt(5.7735 * L / limits.max_acceleration),
                    1.875 * dyaw / limits.max_yaw_rate,
                    # enough time to brake the initial speed
                    2.0 * speed0 / limits.max_acceleration,
                    0.2)
            start = np.concatenate([p, [yaw, pitch]])
            end = np.concatenate([np.asarray(w.position, float), [target_yaw, w.pitch]])
            v_start = np.concatenate([v, [yaw_rate, 0.0]])
            a_start = np.concatenate([a, [0.0, 0.0]])
            coeffs = _quintic(start, v_start, a_start, end, T)
            hold = limits.hold_time if w.view else 0.0
            self.segments.append(_Segment(t, T, coeffs, t + T + hold, k))
            t += T + hold
            p, v, a = np.asarray(w.position, float), np.zeros(3), np.zeros(3)
            yaw, pitch, yaw_rate = target_yaw, w.pitch, 0.0
        self.t_end = t
        self._final = (p, yaw, pitch)

    def segment_at(self, t: float) -> int:
        """Index of the waypoint being approached or held at time t (len if done)."""
        for s in self.segments:
            if t < s.hold_until:
                return s.waypoint_index
        return len(self.segments)

    def sample(self, t: float):
        for s in self.segments:
            if t < s.t0 + s.T:
                tau = max(0.0, t - s.t0)
                q, qd, qdd = _eval_poly(s.coeffs, tau)
                return q[:3], qd[:3], qdd[:3], _wrap(q[3]), qd[3], q[4]
            if t < s.hold_until:
                q, _, _ = _eval_poly(s.coeffs, s.T)
                return q[:3], np.zeros(3), np.zeros(3), _wrap(q[3]), 0.0, q[4]
        p, yaw, pitch = self._final
        return p.copy(), np.zeros(3), np.zeros(3), _wrap(yaw), 0.0, pitch


def hold_trajectory(t0: float, p, yaw: float, pitch: float = 0.0) -> ReferenceTrajectory:
    """A reference that stays at p (hover)."""
    return ReferenceTrajectory(t0, p, np.zeros(3), np.zeros(3), yaw, pitch, [], TrackerConfig())


@dataclasses.dataclass
class ControllerGains:
    # Position loop: natural frequency 4 rad/s, critically damped; attitude loop 18.6 rad/s
    # with the default inertia, damping 1.05 (tuned on a 1 m step: 1 cm overshoot).
    kp: float = 16.0     # 1/s^2, position
    kv: float = 8.0      # 1/s, velocity
    kR: float = 0.8      # N m / rad, attitude
    kw: float = 0.09     # N m s / rad, angular rate


class GeometricController:
    """Rotor thrusts (4,) from a plant state (12,) and a reference sample."""

    def __init__(self, params: QuadrotorConfig = QuadrotorConfig(),
                 gains: ControllerGains = ControllerGains()):
        self.params = params
        self.gains = gains
        self._mixer_inv = np.linalg.inv(params.mixer())
        self._J = np.diag(params.inertia)

    def thrusts(self, state, p_ref, v_ref, a_ref, yaw_ref, yaw_rate_ref=0.0) -> np.ndarray:
        x = np.asarray(state, float)
        p, rpy, v, rpy_dot = x[:3], x[3:6], x[6:9], x[9:12]
        m, g = self.params.mass, self.gains
        R = rpy_to_rotation(rpy)
        w = angular_velocity_body(rpy, rpy_dot)
        # Desired force (world): PD on position plus flatness feed-forward.
        e_p, e_v = p - np.asarray(p_ref), v - np.asarray(v_ref)
        F = m * (-g.kp * e_p - g.kv * e_v + np.asarray(a_ref) + np.array([0, 0, GRAVITY]))
        # Keep the thrust direction within 35 degrees of vertical.
        horizontal = np.linalg.norm(F[:2])
        max_h = math.tan(math.radians(35.0)) * max(F[2], 0.2 * m * GRAVITY)
        if horizontal > max_h:
            F[:2] *= max_h / horizontal
        F[2] = max(F[2], 0.2 * m * GRAVITY)
        z_d = F / np.linalg.norm(F)
        x_c = np.array([math.cos(yaw_ref), math.sin(yaw_ref), 0.0])
        y_d = np.cross(z_d, x_c)
        y_d /= np.linalg.norm(y_d)
        x_d = np.cross(y_d, z_d)
        R_d = np.stack([x_d, y_d, z_d], axis=1)
        thrust = float(F @ R[:, 2])
        e_R_mat = 0.5 * (R_d.T @ R - R.T @ R_d)
        e_R = np.array([e_R_mat[2, 1], e_R_mat[0, 2], e_R_mat[1, 0]])
        w_d = R.T @ R_d @ np.array([0.0, 0.0, yaw_rate_ref])
        e_w = w - w_d
        M = -g.kR * e_R - g.kw * e_w + np.cross(w, self._J @ w)
        u = self._mixer_inv @ np.concatenate([[thrust], M])
        return np.clip(u, 0.0, self.params.max_rotor_thrust)
