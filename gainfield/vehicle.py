"""The vehicle: quadrotor parameters, rotor mixing and the stabilised gimbal camera.

State of Drake's ``QuadrotorPlant`` (12): p_WB (x, y, z), roll-pitch-yaw of R_WB, v_WB,
and the time derivatives of roll-pitch-yaw.  Input (4): rotor thrusts in N (kF = 1), rotor
0 on +x_B, 1 on +y_B, 2 on -x_B, 3 on -y_B; rotors 0 and 2 spin one way, 1 and 3 the other.

The camera hangs on a 2-axis stabilised gimbal under the body origin: the camera looks
along the vehicle's heading (RPY yaw) with a commanded pitch (elevation, positive up),
whatever the airframe's roll and pitch.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from gainfield.camera import view_rotation

GRAVITY = 9.81


@dataclasses.dataclass(frozen=True)
class QuadrotorConfig:
    mass: float = 0.5                 # kg
    arm_length: float = 0.175         # m, rotor centre to body origin
    inertia: tuple = (0.0023, 0.0023, 0.0040)  # kg m^2, principal moments
    kF: float = 1.0
    kM: float = 0.0245                # m: rotor drag torque per newton of thrust
    max_rotor_thrust: float = 3.0     # N per rotor (thrust/weight about 2.4)
    camera_offset: tuple = (0.0, 0.0, -0.06)  # p_BG: gimbal pivot in the body frame

    @property
    def hover_thrust(self) -> float:
        """Thrust per rotor for hover, N."""
        return self.mass * GRAVITY / 4.0 / self.kF

    def mixer(self) -> np.ndarray:
        """A (4 x 4) mapping rotor thrusts u to [total force, Mx, My, Mz] in the body frame."""
        L, kF, kM = self.arm_length, self.kF, self.kM
        return np.array([[kF, kF, kF, kF],
                         [0.0, L * kF, 0.0, -L * kF],
                         [-L * kF, 0.0, L * kF, 0.0],
                         [kM, -kM, kM, -kM]])


def make_quadrotor_plant(params: QuadrotorConfig = QuadrotorConfig()):
    from pydrake.examples import QuadrotorPlant

    return QuadrotorPlant(params.mass, params.arm_length, np.diag(params.inertia), params.kF,
                          params.kM)


def rpy_to_rotation(rpy) -> np.ndarray:
    """R_WB of Drake's RollPitchYaw (extrinsic x-y-z, i.e. Rz(yaw) Ry(pitch) Rx(roll))."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def angular_velocity_body(rpy, rpy_dot) -> np.ndarray:
    """w_WB expressed in B from roll-pitch-yaw and their rates."""
    r, p, _ = rpy
    rd, pd, yd = rpy_dot
    cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
    return np.array([rd - sp * yd, cr * pd + sr * cp * yd, -sr * pd + cr * cp * yd])


def camera_pose(state: np.ndarray, gimbal_pitch: float,
                params: QuadrotorConfig = QuadrotorConfig()) -> np.ndarray:
    """X_WC (4 x 4) of the gimbal camera for a plant state and a pitch command."""
    state = np.asarray(state, float)
    R_WB = rpy_to_rotation(state[3:6])
    X = np.eye(4)
    X[:3, :3] = view_rotation(state[5], gimbal_pitch)
    X[:3, 3] = state[:3] + R_WB @ np.asarray(params.camera_offset)
    return X


def hover_state(p_WB, yaw: float = 0.0) -> np.ndarray:
    x = np.zeros(12)
    x[:3] = p_WB
    x[5] = yaw
    return x
