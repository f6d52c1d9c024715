"""Physics playback of a joint trajectory in MuJoCo: tracking, balance (ZMP) and
self-collisions.

:func:`simulate` drives the robot's joints with PD position servos whose
reference is updated at the robot's control rate ``robot.control_rate`` [Hz];
between two updates the physics steps at the model's ``opt.timestep``. The
robot starts from the trajectory's first frame with its feet resting on the
floor and holds that pose for ``settle`` seconds before the trajectory starts.

The ZMP is the centre of pressure of the foot-floor contact forces MuJoCo
computes; the support polygon is the convex hull of those contact points.

With a free base, an optional balance stabiliser (``stabilizer=True``) runs
at the control rate on top of the servos, as on a real HRP-class robot: it
feeds the base's inclination and angular rate (what an IMU measures) back to
the ankle pitch and roll references (the ankle strategy), see :class:`_Stabilizer`.

Robot metadata keys used when present (else guessed from the model):
``root_joint`` (free joint of the base), ``floor_geom``, ``foot_geoms``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .._interp import interp_row
from .._validate import FloatArray, finite_scalar
from ..errors import RetempoError
from .scene import Scene, place_on_floor, support_margin

if TYPE_CHECKING:
    from ..robot import Robot
    from ..trajectory import JointTrajectory

__all__ = ["SimulationResult", "simulate", "support_margin"]

log = logging.getLogger(__name__)

FALL_HEIGHT_FRACTION = 0.6
"""The robot has fallen when its base is below this fraction of its starting height."""

FALL_TILT = math.radians(45.0)
"""[rad] The robot has fallen when its base tilts more than this from upright."""

SETTLE_DAMPING = 20.0
"""[1/s] Damping rate of the virtual damper on the free base while settling."""

SOFT_SERVO_BANDWIDTH = 20.0
"""[Hz] Bandwidth of the software PD used for joints without a position actuator
and without an effort limit."""

SOFT_SERVO_SATURATION = 0.05
"""[rad] Position error at which the software PD reaches the joint's effort limit."""

STABILIZER_TILT_GAIN = 1.0
"""[rad/rad] Ankle reference offset per radian of base inclination."""

STABILIZER_RATE_GAIN = 0.1
"""[rad/(rad/s)] = [s] Ankle reference offset per rad/s of base angular rate."""

STABILIZER_RATE_FILTER = 0.02
"""[s] Time constant of the first-order low-pass on the measured angular rate (a
gyro signal is filtered before it is fed back; the raw rate carries the contact
vibration)."""

STABILIZER_MAX_OFFSET = 0.25
"""[rad] Largest ankle reference offset the stabiliser applies."""

_AXIS_ALIGNED = 0.9  # |cos| above which a joint axis counts as a pitch (y) or roll (x) axis


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """What :func:`simulate` measured.

    Per-frame arrays are sampled at the trajectory's frame times ``times`` (the
    state at the control tick nearest each frame). Tracking errors are measured
    at every control tick.

    Attributes:
        joint_names: The trajectory's joints that the robot has (the columns of
            ``tracking_rmse``).
        tracking_rmse: (joints,) RMS of measured minus commanded position [rad].
        max_tracking_error: Largest absolute tracking error over all joints and
            ticks [rad].
        joint_max_error: (joints,) largest absolute tracking error per joint [rad].
        times: (frames,) trajectory frame times [s].
        zmp: (frames, 2) zero-moment point (centre of pressure of the foot-floor
            contact forces) in world x, y [m]; NaN without foot contact.
        support_margin: (frames,) signed distance of the ZMP to the edge of the
            support polygon [m], positive inside; ``-inf`` without foot contact.
        com: (frames, 3) centre of mass of the robot in world coordinates [m].
        base_height: (frames,) height of the base body above the floor [m].
        qpos: (frames, nq) MuJoCo ``qpos`` (for playback with :func:`retempo.render`).
        fell: Whether the robot fell (base below 60 % of its starting height,
            base tilted over 45°, or a body other than the feet touched the floor).
        fall_time: Trajectory time of the first fall [s], or ``None``.
        self_collisions: ``(time [s], body, body)`` for each pair of robot bodies
            in contact at any physics step of a control tick, once per tick; the
            time is the end of the tick. Body names are sorted within the pair.
        control_rate: Servo update rate used [Hz].
        floating_base: Whether the base was free (``False``: held fixed).
        stabilizer: Whether the balance stabiliser ran.
    """

    joint_names: tuple[str, ...]
    tracking_rmse: FloatArray
    max_tracking_error: float
    joint_max_error: FloatArray
    times: FloatArray
    zmp: FloatArray
    support_margin: FloatArray
    com: FloatArray
    base_height: FloatArray
    qpos: FloatArray
    fell: bool
    fall_time: float | None
    self_collisions: list[tuple[float, str, str]] = field(default_factory=list)
    control_rate: float = 0.0
    floating_base: bool = True
    stabilizer: bool = False

    def rmse(self, joint: str) -> float:
        """Tracking RMSE of one joint [rad]."""
        try:
            return float(self.tracking_rmse[self.joint_names.index(joint)])
        except ValueError:
            raise RetempoError(f"simulation result has no joint {joint!r}") from None

    @property
    def zmp_inside_fraction(self) -> float:
        """Fraction of frames whose ZMP is strictly inside the support polygon."""
        return float(np.mean(self.support_margin > 0)) if self.support_margin.size else 0.0

    def __repr__(self) -> str:
        return (
            f"SimulationResult({self.times.shape[0]} frames, fell={self.fell},"
            f" max tracking error {self.max_tracking_error:.4f} rad,"
            f" ZMP inside {100 * self.zmp_inside_fraction:.0f}% of frames,"
            f" {len(self.self_collisions)} self-collisions)"
        )


# -- geometry -----------------------------------------------------------------------


def _inertia_diagonal(mujoco: Any, model: Any, data: Any) -> FloatArray:
    """Diagonal of the joint-space inertia matrix in the current pose [kg m², kg]."""
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    try:
        mujoco.mj_fullM(model, data, full)  # MuJoCo >= 4
    except TypeError:
        mujoco.mj_fullM(model, full, data.qM)
    return np.diag(full).copy()


class _Servo:
    def __init__(self, setup: Scene, data: Any) -> None:
        self.s = setup
        if setup.soft_rows.size:
            m = setup.model
            mujoco = setup.mujoco
            dofs = setup.vadr[setup.soft_rows]
            inertia = _inertia_diagonal(mujoco, m, data)[dofs]
            w = 2 * math.pi * SOFT_SERVO_BANDWIDTH
            # Stiff enough to saturate the joint's effort limit at SOFT_SERVO_SATURATION,
            # but below what the explicit stiffness term can integrate stably.
            kp = np.where(
                np.isfinite(setup.soft_hi), setup.soft_hi / SOFT_SERVO_SATURATION, w * w * inertia
            )
            kp = np.minimum(kp, inertia * (0.8 / float(m.opt.timestep)) ** 2)
            setup.soft_kp = kp
            # Critical damping, applied as joint damping so MuJoCo integrates it implicitly.
            setup.soft_kv = 2.0 * np.sqrt(kp * inertia)
            m.dof_damping[dofs] += setup.soft_kv
        self.q_ref = np.zeros(len(setup.robot_joints))
        self.qd_ref = np.zeros(len(setup.robot_joints))

    def command(self, data: Any, q_ref: FloatArray, qd_ref: FloatArray) -> None:
        s = self.s
        self.q_ref, self.qd_ref = q_ref, qd_ref
        if s.act_ids.size:
            rows = s.act_rows
            data.ctrl[s.act_ids] = q_ref[rows] + s.act_lead * qd_ref[rows]

    def apply_soft(self, data: Any) -> None:
        s = self.s
        if not s.soft_rows.size:
            return
        rows = s.soft_rows
        q = data.qpos[s.qadr[rows]]
        qd = data.qvel[s.vadr[rows]]
        # The -kv qd part is the joint damping set in __init__.
        tau = s.soft_kp * (self.q_ref[rows] - q) + s.soft_kv * self.qd_ref[rows]
        data.qfrc_applied[s.vadr[rows]] = np.clip(
            tau, s.soft_lo + s.soft_kv * qd, s.soft_hi + s.soft_kv * qd
        )


class _Stabilizer:
    """Body-inclination feedback through the ankles, run at the servo rate.

    HRP-class robots stand and dance on a stabiliser that corrects the joint
    references from the measured base attitude and the foot force sensors
    (e.g. Kajita et al., "Biped walking stabilization based on linear inverted
    pendulum tracking", IROS 2010, on HRP-4C; HRP-2 runs the same family of
    controllers). This is its simplest part, the ankle strategy: with the base
    tilted by ``(roll, pitch)`` [rad] from its settled attitude and turning at
    ``(ω_x, ω_y)`` [rad/s] (world axes, as an IMU gives them), each ankle pitch
    reference is offset by ``STABILIZER_TILT_GAIN · pitch + STABILIZER_RATE_GAIN · ω_y``
    and each ankle roll reference likewise with ``roll`` and ``ω_x`` (signed by
    the joint axis), clipped to :data:`STABILIZER_MAX_OFFSET`. When the robot
    starts to tip over the toes or the heels, the ankles press the other edge of
    the sole down and bring the base back upright before the foot rolls off.

    Ankle joints: per foot, the nearest joints above the foot body whose axis
    (in the starting pose) is along the world y (pitch) and x (roll) axes.
    Without a free base or two such ankles the stabiliser does nothing.
    """

    def __init__(self, setup: Scene, data: Any) -> None:
        self.s = setup
        model = setup.model
        row_of_jid = {int(j): i for i, j in enumerate(setup.jids)}
        self.pitch_rows: list[int] = []
        self.pitch_sign: list[float] = []
        self.roll_rows: list[int] = []
        self.roll_sign: list[float] = []
        for foot in setup.foot_bodies:
            found: dict[int, tuple[int, float]] = {}
            b = foot
            while b > 0 and len(found) < 2:
                for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
                    if model.jnt_type[j] != setup.mujoco.mjtJoint.mjJNT_HINGE:
                        continue
                    if j not in row_of_jid:
                        continue
                    axis = np.asarray(data.xaxis[j])
                    for k in (0, 1):  # 0: roll (x), 1: pitch (y)
                        if k not in found and abs(axis[k]) > _AXIS_ALIGNED:
                            found[k] = (row_of_jid[j], math.copysign(1.0, axis[k]))
                b = int(model.body_parentid[b])
            if 1 in found:
                self.pitch_rows.append(found[1][0])
                self.pitch_sign.append(found[1][1])
            if 0 in found:
                self.roll_rows.append(found[0][0])
                self.roll_sign.append(found[0][1])
        self.active = setup.free_qadr >= 0 and len(self.pitch_rows) == 2
        self.up0 = np.array([0.0, 0.0, 1.0])
        self.rate = np.zeros(3)
        self.alpha = 1.0

    def set_period(self, period: float) -> None:
        """Control period [s]: sets the rate filter's step."""
        self.alpha = period / (STABILIZER_RATE_FILTER + period)

    def start(self, data: Any) -> None:
        """Takes the current base attitude as upright."""
        self.up0 = np.asarray(data.xmat[self.s.root_body]).reshape(3, 3)[:, 2].copy()

    def offsets(self, data: Any, n_joints: int) -> FloatArray:
        """(joints,) reference offsets [rad] over ``robot.joint_names``."""
        out = np.zeros(n_joints)
        if not self.active:
            return out
        s = self.s
        rot = np.asarray(data.xmat[s.root_body]).reshape(3, 3)
        up = rot[:, 2]
        pitch = math.atan2(up[0], up[2]) - math.atan2(self.up0[0], self.up0[2])
        roll = math.atan2(-up[1], up[2]) - math.atan2(-self.up0[1], self.up0[2])
        omega = rot @ np.asarray(data.qvel[s.free_vadr + 3 : s.free_vadr + 6])
        self.rate += self.alpha * (omega - self.rate)
        omega = self.rate
        cap = STABILIZER_MAX_OFFSET
        dp = STABILIZER_TILT_GAIN * pitch + STABILIZER_RATE_GAIN * float(omega[1])
        dr = STABILIZER_TILT_GAIN * roll + STABILIZER_RATE_GAIN * float(omega[0])
        for r, sign in zip(self.pitch_rows, self.pitch_sign, strict=True):
            out[r] += sign * max(-cap, min(cap, dp))
        for r, sign in zip(self.roll_rows, self.roll_sign, strict=True):
            out[r] += sign * max(-cap, min(cap, dr))
        return out


def simulate(
    trajectory: JointTrajectory,
    robot: Robot,
    *,
    floating_base: bool = True,
    settle: float = 0.5,
    stabilizer: bool = False,
) -> SimulationResult:
    """Play ``trajectory`` on ``robot`` in MuJoCo with PD position servos.

    Args:
        trajectory: Joint positions [rad] over time [s]. Columns the robot does
            not have are ignored; robot joints the trajectory lacks hold
            ``robot.rest_pose``.
        robot: A robot with a MuJoCo model (``robot.model()``).
        floating_base: ``True``: the base is free and must balance on its feet.
            ``False``: the base is held fixed at its standing pose (for
            upper-body tests).
        settle: Time [s] the first frame is held before the trajectory starts,
            so the contacts settle.
        stabilizer: With a free base, run the balance stabiliser (ankle strategy,
            see :class:`_Stabilizer`) at the control rate on top of the
            trajectory: the ankle pitch/roll references get offsets computed from
            the base inclination and angular rate. ``False`` (the default):
            bare position servos, the trajectory is played open loop. The
            stabiliser is only the tilt-feedback part of an HRP-class one: it
            keeps some dances up that fall without it and can upset others.

    Every ``1 / robot.control_rate`` s the servo references are set from the
    trajectory (linearly interpolated) for the end of the coming tick: position
    actuators get ``q_ref + kv/kp · qd_ref`` (a PD on position and velocity
    error); joints without a position actuator (e.g. robots from URDF) get a
    software PD torque whose stiffness reaches the joint's effort limit at
    :data:`SOFT_SERVO_SATURATION` of error, critically damped for the joint's
    inertia. Targets are clipped to the actuators' ``ctrlrange``. The physics runs at the model's
    ``opt.timestep``.

    Returns:
        :class:`SimulationResult`.

    Raises:
        RetempoError: if the robot has no model, none of the trajectory's joints
            belongs to the robot, or the physics diverges.
    """
    from .._optional import import_mujoco
    from ..robot import Robot
    from ..trajectory import JointTrajectory

    if not isinstance(trajectory, JointTrajectory):
        raise RetempoError(
            f"trajectory: expected a JointTrajectory, got {type(trajectory).__name__}"
        )
    if not isinstance(robot, Robot):
        raise RetempoError(f"robot: expected a Robot, got {type(robot).__name__}")
    settle = finite_scalar("settle", settle)
    if settle < 0:
        raise RetempoError(f"settle: must be >= 0 [s], got {settle}")
    run = _Playback(import_mujoco(), trajectory, robot, floating_base)
    run.settle(settle)
    run.start_stabilizer(stabilizer)
    return run.play()


class _Playback:
    """One run of :func:`simulate`: the scene, the references over all of the
    robot's joints, and what is recorded at every servo tick."""

    def __init__(self, mujoco: Any, trajectory: JointTrajectory, robot: Robot, floating: bool):
        self.mujoco, self.robot, self.floating = mujoco, robot, bool(floating)
        model = self.model = robot.model()
        setup = self.setup = Scene(mujoco, model, robot, trajectory.joint_names)
        data = self.data = mujoco.MjData(model)
        self.times = np.asarray(trajectory.times, dtype=np.float64)
        self.t0 = float(self.times[0])
        # Full references over robot.joint_names: trajectory columns, else the rest pose.
        n = self.times.shape[0]
        self.full_q = np.tile(np.asarray(robot.rest_pose, dtype=np.float64), (n, 1))
        cols, rows = setup.tracked_robot_idx, setup.tracked_traj_idx
        self.full_q[:, cols] = np.asarray(trajectory.positions)[:, rows]
        self.full_qd = np.zeros_like(self.full_q)
        self.full_qd[:, cols] = np.asarray(trajectory.velocities())[:, rows]

        # Initial state: first frame, upright base, feet on the floor.
        data.qpos[:] = model.qpos0
        data.qpos[setup.qadr] = self.full_q[0]
        mujoco.mj_kinematics(model, data)
        setup.find_feet(data)
        place_on_floor(setup, data)
        free = setup.free_qadr
        self.base_pose = data.qpos[free : free + 7].copy() if free >= 0 else None
        self.floor_z = setup.floor_height(data)
        self.base_h0 = float(data.xpos[setup.root_body, 2]) - self.floor_z
        if not self.floating and free >= 0:
            # Heavy base DOFs make the reaction of the limbs on the base
            # negligible; its pose is also reset after every step.
            model.dof_armature[setup.free_vadr : setup.free_vadr + 6] = 1e9
        self.servo = _Servo(setup, data)
        self.dt = float(model.opt.timestep)
        self.rate = float(robot.control_rate)
        self.period = 1.0 / self.rate
        self.stab: _Stabilizer | None = None
        self.body_name = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(model.nbody)
        ]
        self.collisions: list[tuple[float, str, str]] = []

    def steps_until(self, k: int) -> int:
        """Physics steps from the trajectory start to servo tick ``k``: ticks fall on
        the physics step nearest ``k / rate`` (e.g. 2 or 3 steps of 2 ms at 200 Hz)."""
        return int(round(k * self.period / self.dt))

    def step(self) -> None:
        setup, data = self.setup, self.data
        self.servo.apply_soft(data)
        self.mujoco.mj_step(self.model, data)
        if not self.floating and setup.free_qadr >= 0:
            data.qpos[setup.free_qadr : setup.free_qadr + 7] = self.base_pose
            data.qvel[setup.free_vadr : setup.free_vadr + 6] = 0.0

    def settle(self, seconds: float) -> None:
        """Hold the first pose for ``seconds``. A damper on the free base drains
        the sway that landing on the compliant contacts and servos excites."""
        setup, data = self.setup, self.data
        self.servo.command(data, self.full_q[0], np.zeros_like(self.full_qd[0]))
        base = setup.free_vadr
        dofs = np.arange(base, base + 6) if base >= 0 else None
        damping = None
        if dofs is not None and self.floating:
            inertia = _inertia_diagonal(self.mujoco, self.model, data)
            damping = SETTLE_DAMPING * inertia[dofs]
        for _ in range(round(seconds / self.dt)):
            if damping is not None:
                data.qfrc_applied[dofs] = -damping * data.qvel[dofs]
            self.step()
        if damping is not None:
            data.qfrc_applied[dofs] = 0.0
        _check_finite(data, self.robot, "while settling on the first frame")

    def start_stabilizer(self, wanted: bool) -> None:
        if not (self.floating and wanted):
            return
        stab = _Stabilizer(self.setup, self.data)
        if not stab.active:
            log.info(
                "simulate: robot %r: no ankle pitch/roll joints found; no stabiliser",
                self.robot.name,
            )
            return
        stab.start(self.data)
        stab.set_period(self.period)
        self.stab = stab

    def _record(self, n_ticks: int) -> None:
        """The per-tick records and the ticks that fall on trajectory frames."""
        self.n_ticks = n_ticks
        ticks = np.round((self.times - self.t0) / self.period).astype(np.intp)
        self.frame_ticks = np.clip(ticks, 0, n_ticks)
        self.want = np.zeros(n_ticks + 1, dtype=bool)
        self.want[self.frame_ticks] = True
        self.errors = np.empty((n_ticks + 1, len(self.setup.tracked)))
        self.tick_zmp = np.full((n_ticks + 1, 2), np.nan)
        self.tick_margin = np.full(n_ticks + 1, -np.inf)
        self.tick_com = np.empty((n_ticks + 1, 3))
        self.tick_h = np.empty(n_ticks + 1)
        self.tick_qpos = np.empty((n_ticks + 1, self.model.nq))

    def measure(self, k: int, t: float) -> bool:
        """Record tick ``k`` (trajectory time ``t``); return whether the robot is down."""
        setup, data = self.setup, self.data
        q_ref = interp_row(self.times, self.full_q, t)
        track_qadr = setup.qadr[setup.tracked_robot_idx]
        self.errors[k] = data.qpos[track_qadr] - q_ref[setup.tracked_robot_idx]
        self.tick_com[k] = data.subtree_com[setup.robot_root]
        self.tick_h[k] = float(data.xpos[setup.root_body, 2]) - self.floor_z
        self.tick_qpos[k] = data.qpos
        if self.want[k]:
            self.tick_zmp[k], self.tick_margin[k] = _zmp(self.mujoco, self.model, data, setup)
        tilt = math.acos(max(-1.0, min(1.0, float(data.xmat[setup.root_body, 8]))))
        return bool(
            self.floating
            and setup.free_qadr >= 0
            and (self.tick_h[k] < FALL_HEIGHT_FRACTION * self.base_h0 or tilt > FALL_TILT)
        )

    def scan_contacts(self, t: float, seen: set[tuple[str, str]]) -> bool:
        """Self-collisions into ``collisions``; return whether a non-foot body touches
        the floor."""
        setup, data = self.setup, self.data
        n = data.ncon
        if n == 0:
            return False
        g1 = np.asarray(data.contact.geom1[:n])
        g2 = np.asarray(data.contact.geom2[:n])
        floor1, floor2 = setup.is_floor[g1], setup.is_floor[g2]
        down = bool(
            np.any(floor1 & setup.robot_geom[g2] & ~setup.is_foot[g2])
            or np.any(floor2 & setup.robot_geom[g1] & ~setup.is_foot[g1])
        )
        selfc = setup.robot_geom[g1] & setup.robot_geom[g2]
        for i in np.flatnonzero(selfc):
            b1 = self.body_name[self.model.geom_bodyid[g1[i]]]
            b2 = self.body_name[self.model.geom_bodyid[g2[i]]]
            pair = (b1, b2) if b1 <= b2 else (b2, b1)
            if pair not in seen:
                seen.add(pair)
                self.collisions.append((t, pair[0], pair[1]))
        return down

    def play(self) -> SimulationResult:
        """Servo the trajectory tick by tick and collect the result."""
        times, t0, data = self.times, self.t0, self.data
        n_ticks = int(math.ceil(float(times[-1] - t0) / self.period - 1e-9))
        self._record(n_ticks)
        fall_time: float | None = None
        if self.measure(0, t0) or self.scan_contacts(t0, set()):
            fall_time = t0
        self.collisions.clear()  # contacts from the settling phase are not the motion's
        for k in range(n_ticks):
            substeps = self.steps_until(k + 1) - self.steps_until(k)
            t_next = t0 + self.steps_until(k + 1) * self.dt
            q_cmd = interp_row(times, self.full_q, t_next)
            if self.stab is not None:
                q_cmd += self.stab.offsets(data, q_cmd.shape[0])
            self.servo.command(data, q_cmd, interp_row(times, self.full_qd, t_next))
            seen: set[tuple[str, str]] = set()
            touched = False
            for _ in range(substeps):
                self.step()
                touched |= self.scan_contacts(t_next, seen)
            if (
                not np.isfinite(data.qpos).all()
                or data.warning[self.mujoco.mjtWarning.mjWARN_BADQACC].number
            ):
                _check_finite(data, self.robot, f"at t = {t_next:.3f} s")
            down = self.measure(k + 1, t_next)
            if fall_time is None and (down or touched):
                fall_time = t_next
        return self.result(fall_time)

    def result(self, fall_time: float | None) -> SimulationResult:
        rmse = np.sqrt(np.mean(self.errors**2, axis=0))
        joint_max = np.max(np.abs(self.errors), axis=0)
        ft = self.frame_ticks
        return SimulationResult(
            joint_names=self.setup.tracked,
            tracking_rmse=_ro(rmse),
            max_tracking_error=float(joint_max.max()),
            joint_max_error=_ro(joint_max),
            times=_ro(self.times.copy()),
            zmp=_ro(self.tick_zmp[ft]),
            support_margin=_ro(self.tick_margin[ft]),
            com=_ro(self.tick_com[ft]),
            base_height=_ro(self.tick_h[ft]),
            qpos=_ro(self.tick_qpos[ft]),
            fell=fall_time is not None,
            fall_time=fall_time,
            self_collisions=self.collisions,
            control_rate=self.rate,
            floating_base=self.floating,
            stabilizer=self.stab is not None,
        )


def _ro(a: FloatArray) -> FloatArray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def _check_finite(data: Any, robot: Robot, when: str) -> None:
    import mujoco

    bad = data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0
    if bad or not np.isfinite(data.qpos).all():
        raise RetempoError(f"robot {robot.name!r}: the simulation diverged {when}")


def _zmp(mujoco: Any, model: Any, data: Any, setup: Scene) -> tuple[FloatArray, float]:
    """Centre of pressure of the foot-floor contact forces on the floor plane and
    its signed distance to the support polygon."""
    n = data.ncon
    if n == 0:
        return np.full(2, np.nan), -math.inf
    g1 = np.asarray(data.contact.geom1[:n])
    g2 = np.asarray(data.contact.geom2[:n])
    sel = np.flatnonzero(
        (setup.is_floor[g1] & setup.is_foot[g2]) | (setup.is_floor[g2] & setup.is_foot[g1])
    )
    if sel.size == 0:
        return np.full(2, np.nan), -math.inf
    h = setup.floor_height(data)
    f6 = np.zeros(6)
    pts = []
    moment = np.zeros(2)
    fz_total = 0.0
    for i in sel:
        c = data.contact[int(i)]
        mujoco.mj_contactForce(model, data, int(i), f6)
        frame = np.asarray(c.frame).reshape(3, 3)
        f = frame.T @ f6[:3]  # force of geom1 on geom2, world frame
        if setup.is_foot[g1[i]]:
            f = -f  # on the foot, whichever side it is
        if f[2] <= 0.0:
            continue
        p = np.asarray(c.pos)
        # Moment balance about the floor plane: the point where the force line
        # crosses z = h.
        moment += p[:2] * f[2] - (p[2] - h) * f[:2]
        fz_total += f[2]
        pts.append(p[:2])
    if fz_total <= 1e-9:
        return np.full(2, np.nan), -math.inf
    zmp = moment / fz_total
    return zmp, support_margin(zmp, np.array(pts))
