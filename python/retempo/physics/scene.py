"""The MuJoCo scene of a robot on the floor, shared by simulation and rendering:
the model with a floor and lights, placing the robot on the floor, and the
support polygon of its contacts."""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validate import FloatArray
from ..errors import RetempoError

if TYPE_CHECKING:
    from ..robot import Robot

__all__ = ["Scene", "geom_corners", "place_on_floor", "support_margin"]

log = logging.getLogger(__name__)


def _point_segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> float:
    ab = b - a
    denom = float(ab @ ab)
    s = 0.0 if denom == 0.0 else min(1.0, max(0.0, float((p - a) @ ab) / denom))
    return float(np.hypot(*(p - (a + s * ab))))


def support_margin(point: Any, contacts: Any) -> float:
    """Signed distance [m] from ``point`` (x, y) to the edge of the convex hull of
    ``contacts`` ((n, 2) points): positive inside, negative outside. With fewer
    than three points, or collinear points, the hull is a segment or a point and
    the result is minus the distance to it. ``-inf`` for no contacts or a NaN point."""
    from scipy.spatial import ConvexHull, QhullError

    p = np.asarray(point, dtype=np.float64).reshape(2)
    pts = np.asarray(contacts, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0 or not np.isfinite(p).all():
        return -math.inf
    pts = np.unique(np.round(pts, 9), axis=0)
    hull = None
    if pts.shape[0] >= 3:
        try:
            hull = ConvexHull(pts)
        except QhullError:
            hull = None  # collinear: fall through to the segment case
    if hull is None:
        if pts.shape[0] == 1:
            return -float(np.hypot(*(p - pts[0])))
        # Degenerate hull: the segment between the extreme points along the line.
        centre = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - centre)
        s = (pts - centre) @ vt[0]
        return -_point_segment_distance(p, pts[np.argmin(s)], pts[np.argmax(s)])
    verts = pts[hull.vertices]  # counter-clockwise
    dist = min(
        _point_segment_distance(p, verts[i], verts[(i + 1) % len(verts)]) for i in range(len(verts))
    )
    # Inside when on the inner side of every facet (n·x + d <= 0).
    inside = bool(np.all(hull.equations[:, :2] @ p + hull.equations[:, 2] <= 0.0))
    return dist if inside else -dist


def geom_corners(mujoco: Any, model: Any, data: Any, g: int) -> FloatArray:
    """World points bounding geom ``g``: mesh vertices, or bounding-box corners
    (exact for boxes)."""
    mesh = int(model.geom_dataid[g])
    if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and mesh >= 0:
        adr, num = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        local = model.mesh_vert[adr : adr + num].astype(np.float64)
    else:
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        local = model.geom_aabb[g, :3] + signs * model.geom_aabb[g, 3:]
    return data.geom_xpos[g] + local @ data.geom_xmat[g].reshape(3, 3).T


# -- model introspection --------------------------------------------------------------


class Scene:
    """Joint/actuator/geom bookkeeping for one robot model."""

    def __init__(self, mujoco: Any, model: Any, robot: Robot, traj_names: tuple[str, ...]):
        self.mujoco = mujoco
        self.model = model
        meta = robot.metadata
        jnt = mujoco.mjtObj.mjOBJ_JOINT
        geom = mujoco.mjtObj.mjOBJ_GEOM

        # Joints: the robot's, with the trajectory's columns where it gives them.
        self.robot_joints = robot.joint_names
        self.jids = np.array([mujoco.mj_name2id(model, jnt, j) for j in robot.joint_names])
        if (self.jids < 0).any():
            bad = robot.joint_names[int(np.flatnonzero(self.jids < 0)[0])]
            raise RetempoError(f"robot {robot.name!r}: MuJoCo model has no joint {bad!r}")
        self.qadr = model.jnt_qposadr[self.jids].astype(np.intp)
        self.vadr = model.jnt_dofadr[self.jids].astype(np.intp)
        index = {j: i for i, j in enumerate(robot.joint_names)}
        self.tracked = tuple(j for j in traj_names if j in index)
        if not self.tracked:
            raise RetempoError(
                f"trajectory: none of its joints {list(traj_names[:4])}... belongs to robot"
                f" {robot.name!r}"
            )
        ignored = [j for j in traj_names if j not in index]
        if ignored:
            log.warning("simulate: robot %r has no joints %s; ignored", robot.name, ignored)
        self.tracked_robot_idx = np.array([index[j] for j in self.tracked], dtype=np.intp)
        self.tracked_traj_idx = np.array([traj_names.index(j) for j in self.tracked], np.intp)

        # Servos: position actuators (gain kp, bias -kp q - kv qdot) where the model
        # has them, else a software PD on the joint torque.
        act_of_joint: dict[int, int] = {}
        for a in range(model.nu):
            if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
                continue
            kp = float(model.actuator_gainprm[a, 0])
            is_position = (
                model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
                and model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
                and kp > 0
                and math.isclose(float(model.actuator_biasprm[a, 1]), -kp, rel_tol=1e-9)
            )
            if is_position:
                act_of_joint.setdefault(int(model.actuator_trnid[a, 0]), a)
        self.act = np.array([act_of_joint.get(int(j), -1) for j in self.jids], dtype=np.intp)
        has_act = self.act >= 0
        self.act_rows = np.flatnonzero(has_act)
        self.act_ids = self.act[has_act]
        kp = model.actuator_gainprm[self.act_ids, 0]
        kv = -model.actuator_biasprm[self.act_ids, 2]
        # ctrl = q_ref + (kv/kp) qd_ref turns kp(ctrl - q) - kv qd into a PD on both
        # position and velocity error, as servos that receive a velocity reference do.
        self.act_lead = np.where(kp > 0, kv / np.where(kp > 0, kp, 1.0), 0.0)
        self.soft_rows = np.flatnonzero(~has_act)
        self.soft_kp = np.zeros(0)
        self.soft_kv = np.zeros(0)
        if self.soft_rows.size:
            log.info(
                "simulate: robot %r has no position actuator for %d joints (e.g. %s);"
                " using a software PD",
                robot.name,
                self.soft_rows.size,
                robot.joint_names[int(self.soft_rows[0])],
            )
        lim = model.jnt_actfrclimited[self.jids[self.soft_rows]].astype(bool)
        rng = model.jnt_actfrcrange[self.jids[self.soft_rows]]
        self.soft_lo = np.where(lim, rng[:, 0], -np.inf)
        self.soft_hi = np.where(lim, rng[:, 1], np.inf)

        # Base: the free joint of the robot's root body.
        self.free_qadr = -1
        self.free_vadr = -1
        self.root_body = 0
        root_joint = meta.get("root_joint")
        free_ids = [
            j
            for j in range(model.njnt)
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
            and model.body_parentid[model.jnt_bodyid[j]] == 0
        ]
        if root_joint is not None:
            jid = mujoco.mj_name2id(model, jnt, str(root_joint))
            free_ids = [jid] if jid in free_ids else free_ids
        if free_ids:
            j = free_ids[0]
            self.free_qadr = int(model.jnt_qposadr[j])
            self.free_vadr = int(model.jnt_dofadr[j])
            self.root_body = int(model.jnt_bodyid[j])
        else:
            self.root_body = int(model.body_rootid[model.jnt_bodyid[self.jids[0]]])
        self.robot_root = int(model.body_rootid[self.root_body])

        # Floor: the named geom, else the planes on the world body.
        floor_name = meta.get("floor_geom")
        fid = -1 if floor_name is None else mujoco.mj_name2id(model, geom, str(floor_name))
        if fid >= 0:
            self.floor = np.array([fid], dtype=np.intp)
        else:
            self.floor = np.array(
                [
                    g
                    for g in range(model.ngeom)
                    if model.geom_bodyid[g] == 0
                    and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE
                ],
                dtype=np.intp,
            )
        self.is_floor = np.zeros(model.ngeom, dtype=bool)
        self.is_floor[self.floor] = True
        self.robot_geom = model.body_rootid[model.geom_bodyid] == self.robot_root
        self.robot_geom &= model.geom_bodyid != 0
        self._foot_names = meta.get("foot_geoms")
        self.is_foot = np.zeros(model.ngeom, dtype=bool)
        self.foot_bodies: list[int] = []

    def find_feet(self, data: Any) -> None:
        """Foot geoms: all geoms of the bodies of the named foot geoms, or of the
        bodies whose floor-colliding geometry is lowest in the current pose."""
        mujoco, model = self.mujoco, self.model
        geom = mujoco.mjtObj.mjOBJ_GEOM
        bodies: set[int] = set()
        if self._foot_names:
            for name in self._foot_names:
                g = mujoco.mj_name2id(model, geom, str(name))
                if g < 0:
                    raise RetempoError(f"robot metadata: foot geom {name!r} is not in the model")
                bodies.add(int(model.geom_bodyid[g]))
        else:
            lows: dict[int, float] = {}
            for g in np.flatnonzero(self.robot_geom):
                if not self._collides_with_floor(int(g)):
                    continue
                b = int(model.geom_bodyid[g])
                z = float(geom_corners(mujoco, model, data, int(g))[:, 2].min())
                lows[b] = min(lows.get(b, math.inf), z)
            if lows:
                lowest = min(lows.values())
                bodies = {b for b, z in lows.items() if z <= lowest + 0.02}
        # Toes and other links below a foot body belong to the foot.
        self.foot_bodies = sorted(bodies)
        feet = set(bodies)
        for b in range(model.nbody):
            p = b
            while p > 0:
                if p in bodies:
                    feet.add(b)
                    break
                p = int(model.body_parentid[p])
        self.is_foot = np.isin(model.geom_bodyid, list(feet)) & self.robot_geom

    def _collides_with_floor(self, g: int) -> bool:
        m = self.model
        return any(
            (m.geom_contype[g] & m.geom_conaffinity[f])
            or (m.geom_contype[f] & m.geom_conaffinity[g])
            for f in self.floor
        )

    def floor_height(self, data: Any) -> float:
        return float(data.geom_xpos[self.floor[0], 2]) if self.floor.size else 0.0

    def lowest_foot(self, data: Any) -> float:
        feet = np.flatnonzero(self.is_foot)
        if feet.size == 0:
            return math.nan
        return min(
            float(geom_corners(self.mujoco, self.model, data, int(g))[:, 2].min()) for g in feet
        )


def place_on_floor(setup: Scene, data: Any) -> None:
    """Shift the free base vertically so the lowest foot point touches the floor."""
    mujoco, model = setup.mujoco, setup.model
    mujoco.mj_kinematics(model, data)
    if setup.free_qadr < 0:
        return
    low = setup.lowest_foot(data)
    if math.isfinite(low):
        data.qpos[setup.free_qadr + 2] += setup.floor_height(data) - low
        mujoco.mj_kinematics(model, data)


# -- simulation -----------------------------------------------------------------------
