"""State estimation: motion capture fused with the IMU, with the mocap latency compensated.

The controller never sees truth. It sees this filter's output:

- **prediction** at every IMU sample: the attitude integrates the bias-corrected gyro; the
  velocity and position integrate the specific force rotated to the world, minus gravity;
- **correction** at every mocap pose, against the state the filter had *when the pose was
  captured* (a short history of predictions is kept for that), applied to the present state.
  This is the delayed-measurement scheme of PX4's EKF2 output predictor, with fixed gains
  (a steady-state complementary filter) instead of a covariance.

Translational gains come from a third-order observer with all poles at −ω_n (position,
velocity and an acceleration bias): per second, L1 = 3 ω_n, L2 = 3 ω_n², L3 = ω_n³. Attitude
is corrected by a fraction of the rotation error each pose, and the gyro bias integrates it.

Pure: `predict(sample)` and `correct(pose)` take data with its time; no clock, no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TypeAlias

from mypy_extensions import mypyc_attr

from companion.messages import ImuSample, MocapPose, Quat, Vec3
from companion.quaternion import quat_from_rotation_vector, quat_multiply, quat_normalize, quat_rotate
from companion.vehicle import GRAVITY_M_S2

# (time, predicted position, predicted attitude, position correction so far, attitude correction so far)
_Snapshot: TypeAlias = tuple[float, Vec3, Quat, Vec3, Vec3]


STARTUP_BIAS_GAIN_FACTOR = 5.0  # the gyro bias gain is this much larger for the first poses after a (re)start
STARTUP_BIAS_POSES = 50  # half a second at 100 Hz


INCONSISTENT_SHARE_S = 0.25  # the time constant over which the share of rejected poses is averaged
FRESH_POSES = 2.5  # the consistency gate applies while a pose was fused within this many pose periods


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """Filter gains and limits."""

    position_bandwidth_rad_s: float = 12.0  # ω_n of the translational observer
    attitude_gain: float = 0.15  # fraction of the attitude error removed per pose
    gyro_bias_gain: float = 0.1  # per pose, rad/s per rad of error: bias settles in ~1.5 s
    history_s: float = 0.1  # longest mocap latency that can be compensated
    converge_poses: int = 20  # poses before the estimate is called converged
    converge_position_error_m: float = 0.01  # innovation below which a pose counts as consistent
    rate_filter_hz: float = 100.0  # first-order low-pass of the body rates handed to the controller
    gate_m: float = 0.3  # a pose this far from the prediction is rejected as a jump, not fused
    # Once settled, a pose this far from the prediction is not fused either: the four experiments'
    # innovations stay below 4 mm, so this is a second source or a corrupted stream (spoofed poses
    # mixed with the real ones), not noise. Its share of the poses is what the failsafe watches.
    consistency_gate_m: float = 0.05


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class Estimate:
    """What the controller sees at `time_s`."""

    time_s: float
    position_w_m: Vec3
    velocity_w_m_s: Vec3
    attitude_wxyz: Quat
    rate_b_rad_s: Vec3
    gyro_bias_b_rad_s: Vec3
    converged: bool
    last_innovation_m: float
    last_attitude_innovation_rad: float = 0.0
    # a pose has been fused since the (re)start: before it the position and attitude are placeholders
    # (zero, level), which telemetry must not report (PX4 streams LOCAL_POSITION_NED only while xy_valid)
    initialised: bool = False

    def __init__(
        self, time_s: float, position_w_m: Vec3, velocity_w_m_s: Vec3, attitude_wxyz: Quat, rate_b_rad_s: Vec3,
        gyro_bias_b_rad_s: Vec3, converged: bool, last_innovation_m: float, last_attitude_innovation_rad: float = 0.0,
        initialised: bool = False,
    ) -> None:
        object.__setattr__(self, "time_s", time_s)
        object.__setattr__(self, "position_w_m", position_w_m)
        object.__setattr__(self, "velocity_w_m_s", velocity_w_m_s)
        object.__setattr__(self, "attitude_wxyz", attitude_wxyz)
        object.__setattr__(self, "rate_b_rad_s", rate_b_rad_s)
        object.__setattr__(self, "gyro_bias_b_rad_s", gyro_bias_b_rad_s)
        object.__setattr__(self, "converged", converged)
        object.__setattr__(self, "last_innovation_m", last_innovation_m)
        object.__setattr__(self, "last_attitude_innovation_rad", last_attitude_innovation_rad)
        object.__setattr__(self, "initialised", initialised)


def rotation_error_b(estimate: Quat, measured: Quat) -> Vec3:
    """Small rotation vector (body frame) taking `estimate` to `measured`: 2·vec(q̂⁻¹ ⊗ q)."""
    w, x, y, z = quat_multiply((estimate[0], -estimate[1], -estimate[2], -estimate[3]), measured)
    if w < 0.0:  # the shorter way round
        w, x, y, z = -w, -x, -y, -z
    return (2.0 * x, 2.0 * y, 2.0 * z)


@mypyc_attr(serializable=True)
class Estimator:
    """Mocap + IMU fusion. Feed it samples in time order; read `estimate()`."""

    def __init__(self, config: EstimatorConfig = EstimatorConfig()) -> None:
        self.config = config
        wn = config.position_bandwidth_rad_s
        self._l1, self._l2, self._l3 = 3.0 * wn, 3.0 * wn * wn, wn * wn * wn
        self.reset()

    def reset(self) -> None:
        self._initialised = False
        self._t = 0.0
        self._p = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._q: Quat = (1.0, 0.0, 0.0, 0.0)
        self._accel_bias_w = [0.0, 0.0, 0.0]
        self._gyro_bias = [0.0, 0.0, 0.0]
        self._rate = [0.0, 0.0, 0.0]
        self._rate_dt = -1.0
        self._rate_gain = 0.0
        self._history: deque[_Snapshot] = deque()
        self._pos_correction = (0.0, 0.0, 0.0)
        self._att_correction = (0.0, 0.0, 0.0)
        self._good_poses = 0
        self._poses_fused = 0
        self._innovation = math.inf
        self._last_pose_time = -math.inf
        self.poses_rejected = 0
        self.poses_gated = 0
        self.jumps_in_a_row = 0
        self.inconsistent_share = 0.0  # share of the poses rejected (consistency gate), over INCONSISTENT_SHARE_S
        self._last_fused_s = -math.inf
        self._pose_period_s = 0.01  # the mocap's pose period, learnt from the fused poses
        self._att_innovation = 0.0

    @property
    def initialised(self) -> bool:
        return self._initialised

    def predict(self, sample: ImuSample) -> None:
        """Propagate to the sample's time with its gyro and accelerometer."""
        if not self._initialised:
            return
        dt = sample.time_s - self._t
        if dt <= 0.0 or dt > 0.1:
            # Out of order, duplicate, or after a long gap: take the time, do not integrate.
            self._t = max(self._t, sample.time_s)
            return
        gb = self._gyro_bias
        wx, wy, wz = (sample.gyro_b_rad_s[0] - gb[0], sample.gyro_b_rad_s[1] - gb[1], sample.gyro_b_rad_s[2] - gb[2])
        if dt != self._rate_dt:  # the IMU period rarely changes: keep the filter coefficient
            self._rate_dt = dt
            self._rate_gain = 1.0 - math.exp(-2.0 * math.pi * self.config.rate_filter_hz * dt)
        a = self._rate_gain
        r = self._rate
        r[0] += a * (wx - r[0])
        r[1] += a * (wy - r[1])
        r[2] += a * (wz - r[2])
        # Half a step of rotation, applied twice: the midpoint attitude rotates the specific force.
        half = quat_from_rotation_vector(0.5 * wx * dt, 0.5 * wy * dt, 0.5 * wz * dt)
        q_mid = quat_multiply(self._q, half)
        fx, fy, fz = quat_rotate(q_mid, sample.accel_b_m_s2)
        ab = self._accel_bias_w
        ax, ay, az = fx - ab[0], fy - ab[1], fz - ab[2] - GRAVITY_M_S2
        p, v = self._p, self._v
        hdt2 = 0.5 * dt * dt
        p[0] += v[0] * dt + ax * hdt2
        p[1] += v[1] * dt + ay * hdt2
        p[2] += v[2] * dt + az * hdt2
        v[0] += ax * dt
        v[1] += ay * dt
        v[2] += az * dt
        self._q = quat_normalize(quat_multiply(q_mid, half))
        self._t = sample.time_s
        self._remember()

    def _remember(self) -> None:
        h = self._history
        h.append((self._t, (self._p[0], self._p[1], self._p[2]), self._q, self._pos_correction, self._att_correction))
        horizon = self._t - self.config.history_s
        while h and h[0][0] < horizon:
            h.popleft()

    def _state_at(self, time_s: float) -> _Snapshot | None:
        """The history entry nearest `time_s` (the state the filter had when the pose was captured)."""
        h = self._history
        if not h or time_s < h[0][0] - 0.005:
            return None
        later = h[-1]
        for entry in reversed(h):
            if entry[0] <= time_s:
                return entry if time_s - entry[0] <= later[0] - time_s else later
            later = entry
        return later

    def correct(self, pose: MocapPose) -> bool:
        """Fuse a mocap pose valid at `pose.time_s`. Returns False when it cannot be used."""
        values = pose.position_w_m + pose.attitude_wxyz
        qw, qx, qy, qz = pose.attitude_wxyz
        if not all(map(math.isfinite, values)) or abs(qw * qw + qx * qx + qy * qy + qz * qz - 1.0) > 0.05:
            self.poses_rejected += 1
            return False
        q_meas = quat_normalize(pose.attitude_wxyz)
        if not self._initialised:
            self._p = list(pose.position_w_m)
            self._v = [0.0, 0.0, 0.0]
            self._q = q_meas
            self._t = max(self._t, pose.time_s)
            self._initialised = True
            self._last_pose_time = pose.time_s
            self._remember()
            return True
        past = self._state_at(pose.time_s)
        if past is None or pose.time_s <= self._last_pose_time:
            self.poses_rejected += 1
            return False
        dt = pose.time_s - self._last_pose_time
        self._last_pose_time = pose.time_s
        # min(dt, 0.05), and the mins below, as conditionals with the builtin's exact semantics: a builtin
        # min of two floats costs ~1 300 instructions, the comparison ~130
        dt = 0.05 if 0.05 < dt else dt
        # The past state, plus every correction applied since it was stored (so a latency longer
        # than the pose period does not count one error twice).
        _, p_then, q_then, pc_then, ac_then = past
        pc, ac = self._pos_correction, self._att_correction
        ex = pose.position_w_m[0] - (p_then[0] + pc[0] - pc_then[0])
        ey = pose.position_w_m[1] - (p_then[1] + pc[1] - pc_then[1])
        ez = pose.position_w_m[2] - (p_then[2] + pc[2] - pc_then[2])
        self._innovation = math.sqrt(ex * ex + ey * ey + ez * ez)
        rx, ry, rz = rotation_error_b(q_then, q_meas)
        # Small-angle bookkeeping of the attitude corrections made since the stored state.
        ac = self._att_correction
        rx, ry, rz = rx - (ac[0] - ac_then[0]), ry - (ac[1] - ac_then[1]), rz - (ac[2] - ac_then[2])
        self._att_innovation = math.sqrt(rx * rx + ry * ry + rz * rz)
        if self._innovation > self.config.gate_m and self._good_poses >= self.config.converge_poses:
            # A jump (a re-zeroed or swapped rigid body, a reflection): do not fly to it. The
            # failsafes see `jumps_in_a_row` grow and the vehicle descends blind.
            self.poses_gated += 1
            self.jumps_in_a_row += 1
            return False
        # The consistency gate: a second source mixed into the real one (spoofed poses) shows as
        # poses far from a prediction that the real ones keep correct. It applies only while the
        # prediction is fresh (a pose fused within FRESH_POSES pose periods: after a dropout the
        # IMU's coasting error may exceed it, and the first pose back must be fused) and while
        # most poses pass (else the prediction is what is off, and only fusing recovers it).
        since_fused = pose.time_s - self._last_fused_s
        fresh = since_fused <= FRESH_POSES * self._pose_period_s
        if self._poses_fused >= self.config.converge_poses and fresh:
            rejected = self._innovation > self.config.consistency_gate_m
            weight = dt / INCONSISTENT_SHARE_S
            self.inconsistent_share += (float(rejected) - self.inconsistent_share) * (weight if weight < 1.0 else 1.0)
            if rejected and self.inconsistent_share < 0.5:
                self.poses_gated += 1
                return False
        self.jumps_in_a_row = 0
        if math.isfinite(since_fused) and since_fused > 0.0:
            self._pose_period_s += ((0.1 if 0.1 < since_fused else since_fused) - self._pose_period_s) * 0.05
        self._last_fused_s = pose.time_s
        k1, k2, k3 = self._l1 * dt, self._l2 * dt, self._l3 * dt
        p, v, ab = self._p, self._v, self._accel_bias_w
        p[0] += k1 * ex
        p[1] += k1 * ey
        p[2] += k1 * ez
        v[0] += k2 * ex
        v[1] += k2 * ey
        v[2] += k2 * ez
        ab[0] -= k3 * ex
        ab[1] -= k3 * ey
        ab[2] -= k3 * ez
        self._pos_correction = (pc[0] + k1 * ex, pc[1] + k1 * ey, pc[2] + k1 * ez)
        ka, kb = self.config.attitude_gain, self.config.gyro_bias_gain
        self._poses_fused += 1
        if self._poses_fused <= STARTUP_BIAS_POSES:
            # For half a second after a (re)start — at power-up, and after the failsafe restarted a
            # diverged estimate — the bias is learned faster: a restart after an 8 rad/s gyro bias
            # step otherwise flew its landing on a yaw rate that was mostly bias for 1.5 s
            # (touchdown 1.5–1.7 m/s; 0.3–0.4 m/s with this).
            kb *= STARTUP_BIAS_GAIN_FACTOR
        self._att_correction = (ac[0] + ka * rx, ac[1] + ka * ry, ac[2] + ka * rz)
        self._q = quat_normalize(quat_multiply(self._q, quat_from_rotation_vector(ka * rx, ka * ry, ka * rz)))
        gb = self._gyro_bias
        gb[0] -= kb * rx
        gb[1] -= kb * ry
        gb[2] -= kb * rz
        if self._innovation < self.config.converge_position_error_m:
            good, most = self._good_poses + 1, self.config.converge_poses
            self._good_poses = most if most < good else good
        else:
            self._good_poses = 0
        return True

    def estimate(self) -> Estimate:
        return Estimate(
            time_s=self._t,
            position_w_m=(self._p[0], self._p[1], self._p[2]),
            velocity_w_m_s=(self._v[0], self._v[1], self._v[2]),
            attitude_wxyz=self._q,
            rate_b_rad_s=(self._rate[0], self._rate[1], self._rate[2]),
            gyro_bias_b_rad_s=(self._gyro_bias[0], self._gyro_bias[1], self._gyro_bias[2]),
            converged=self._initialised and self._good_poses >= self.config.converge_poses,
            last_innovation_m=self._innovation,
            last_attitude_innovation_rad=self._att_innovation,
            initialised=self._initialised,
        )
