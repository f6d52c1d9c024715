"""Retargeting: human motion capture → robot upper-body joint trajectories.

:func:`retarget` reproduces the *geometry* of the human upper body, not its
joint angles (a human shoulder and a robot shoulder have different axes).

Frames (built the same way for the human and for the robot):

* **torso frame** ``T``: *up* runs from the pelvis to the base of the neck,
  *left* from the right shoulder to the left shoulder (made orthogonal to *up*),
  *forward* = left x up. Columns (forward, left, up), so with the robot's
  usual x-forward / z-up convention the robot's torso frame is the identity
  when it stands at its zero pose.
* **pelvis frame** ``P``: *up* is the vertical (human: the rest skeleton's up;
  robot: its base, which stands level), *forward* the heading of the pelvis
  (root/hips joint) in the horizontal plane. The pelvis tilt is left out on
  purpose: a human pelvis tilts forward even with an upright trunk, while a
  robot's base stays level.
* **head frame** ``H``: the head joint/body carries the torso frame of the rest
  (zero) pose rigidly.

Per frame:

1. *Chest/waist* joints: ``P_r^T T_r(q) = P_h^T T_h`` (orientation of the
   torso relative to the pelvis), by a batched damped least-squares (DLS)
   solve, clipped to the limits. *Neck*: ``T_r^T H_r(q) = T_h^T H_h``.
2. *Arms*: the human upper-arm (shoulder → elbow) and forearm (elbow → wrist)
   directions, expressed in the human torso frame, become targets in the
   robot's torso frame (after the chest solve, so a clipped chest does not
   change the angle between arm and spine). The elbow angle comes from the
   angle between upper arm and forearm (inverting the robot's bend-vs-angle
   curve); the shoulder rotation from the two directions (a triad), decomposed
   into the shoulder joints when their axes are coordinate axes at the zero
   pose (HRP-2, JVRC-1 and most humanoids); the shoulder yaw is thus set by
   the forearm direction. Of the two Euler solutions (and the 2π-shifts of each
   angle) a Viterbi pass picks the path that is continuous and within the
   limits. Where the elbow is nearly straight the yaw is undefined, and near
   gimbal lock only a sum of two shoulder angles is: there the last shoulder
   angle is interpolated in time from the frames around it. A few batched DLS
   iterations then refine all arm joints under the limits (this is also the
   whole solver for shoulders whose axes are not coordinate axes). Where the
   per-frame solution still moves a joint faster than the human arm moves
   (:data:`_SPEED_FACTOR` times its local segment angular speed, or the joint's
   velocity limit when that is higher: the arm passing shoulder gimbal lock,
   where only a sum of two angles is defined, or a limit forcing a branch
   change), a DLS tracker warm-started from the previous frame, with steps
   bounded to that speed, replaces it until it rejoins the per-frame solution:
   the redundancy is resolved by continuity, so the joints swing between
   equivalent solutions no faster than the human arm moves.
3. Wrists, forearm-twist joints and every joint outside the chains above stay at
   ``robot.rest_pose`` (the hand orientation is not retargeted). The human input
   is smoothed only against the capture's frame-to-frame jitter
   (:data:`_SMOOTH_SIGMA`); angles are unwrapped so they never jump by 2π.

Robot kinematics come from a batched forward kinematics of ``robot.model()``'s
body tree (the same equations as ``mujoco.mj_kinematics``).

Human joints are found through a *name map* ``{role: joint name}`` with the
roles :data:`ROLES`; defaults exist for CMU ASF skeletons, Character Creator
(``CC_Base_*``), Mixamo (``mixamorig:*``) and generic BVH rigs
(``Hips``/``Neck``/``LeftArm``/``LeftForeArm``/``LeftHand``...), detected by name.
"""

from .balance import balance_legs
from .kinematics import LIMIT_ROOM, keep_inside
from .names import DEFAULT_NAME_MAPS, ROLES, detect_name_map
from .report import RetargetReport
from .solve import retarget

__all__ = [
    "DEFAULT_NAME_MAPS",
    "LIMIT_ROOM",
    "ROLES",
    "RetargetReport",
    "balance_legs",
    "detect_name_map",
    "keep_inside",
    "retarget",
]
