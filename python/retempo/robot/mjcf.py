"""MJCF robots through MuJoCo (:func:`load_mjcf`), with MuJoCo's messages and
warnings tied to the file and line."""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .._optional import import_mujoco
from .._validate import positive_scalar
from ..errors import RetempoError
from ..limits import JointLimits

if TYPE_CHECKING:
    pass

from .compile import compile_mjcf, element_line
from .files import RobotWarning
from .model import DEFAULT_VELOCITY_LIMIT, Robot
from .tree import default_roles


def _numeric(mujoco: Any, model: Any, name: str) -> float | None:
    nid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    if nid < 0:
        return None
    adr, size = model.numeric_adr[nid], model.numeric_size[nid]
    if size < 1:
        return None
    return float(model.numeric_data[adr])


def load_mjcf(
    path: str | Path,
    *,
    name: str | None = None,
    upper_body: Sequence[str] | None = None,
    control_rate: float | None = None,
    segments: Mapping[str, tuple[str, str]] | None = None,
    rest_pose: ArrayLike | None = None,
    default_velocity: float = DEFAULT_VELOCITY_LIMIT,
) -> Robot:
    """A :class:`Robot` from any MJCF file.

    Joints are the model's hinge and slide joints. Position limits are the
    joint ``range`` (``±inf`` for unlimited joints). Velocity limits [rad/s]
    come from ``<custom><numeric name="velocity_limit:JOINT" data="..."/>``, and
    acceleration limits [rad/s²] from ``acceleration_limit:JOINT`` (used only
    when every joint has one). Joints without a velocity limit get
    ``default_velocity`` (π rad/s) with a :class:`RobotWarning`.

    ``control_rate`` [Hz] defaults to ``<numeric name="control_rate">`` or else
    ``1 / timestep``; ``rest_pose`` to the keyframe named ``home`` or else 0
    clipped into the limits; ``upper_body`` and ``segments`` are guessed from
    names (:func:`guess_upper_body`, :func:`guess_segments`) unless given.

    The file is untrusted input: the files it names (``<mesh file>``, ``<texture file>``,
    ``<hfield file>``, ``<include file>``, ``<compiler meshdir>``, ...) must be regular
    files inside its folder, not under /proc, /sys or /dev, and not reached through a
    symbolic link to outside; otherwise a :class:`RetempoError` naming the file, line and
    attribute is raised before MuJoCo opens anything. MuJoCo's own errors are raised as
    :class:`RetempoError` starting with ``file:line:``.
    """
    mujoco = import_mujoco()
    path = Path(path)
    model = compile_mjcf(mujoco, path)
    hinge_slide = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    joints: list[str] = []
    lower: list[float] = []
    upper: list[float] = []
    vel: list[float] = []
    acc: list[float | None] = []
    defaulted: list[str] = []
    qadr: list[int] = []
    for j in range(model.njnt):
        if int(model.jnt_type[j]) not in hinge_slide:
            continue
        jname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        if not jname:
            line = element_line(path, ("joint", "name", ""), ("joint", None, None))
            raise RetempoError(f"{path}:{line}: joint #{j} has no name; retempo needs named joints")
        joints.append(jname)
        qadr.append(int(model.jnt_qposadr[j]))
        if model.jnt_limited[j]:
            lower.append(float(model.jnt_range[j, 0]))
            upper.append(float(model.jnt_range[j, 1]))
        else:
            lower.append(-math.inf)
            upper.append(math.inf)
        v = _numeric(mujoco, model, f"velocity_limit:{jname}")
        if v is None:
            defaulted.append(jname)
            v = positive_scalar("default_velocity", default_velocity)
        vel.append(v)
        acc.append(_numeric(mujoco, model, f"acceleration_limit:{jname}"))
    if not joints:
        raise RetempoError(f"{path}: the model has no hinge or slide joints")
    if defaulted:
        warnings.warn(
            f"{path}: no velocity_limit for {len(defaulted)} joint(s) ({', '.join(defaulted[:5])}"
            f"{', ...' if len(defaulted) > 5 else ''}); using {default_velocity:g} rad/s",
            RobotWarning,
            stacklevel=2,
        )
    accel = [a for a in acc if a is not None]
    try:
        limits = JointLimits(
            joints, lower, upper, vel, accel if len(accel) == len(joints) else None
        )
    except RetempoError as exc:
        # The limits come from the joints' ranges and the custom numerics.
        named = re.findall(r"'([^']+)'", str(exc))
        hints = [
            ("numeric", "name", f"{k}_limit:{n}")
            for n in named
            for k in ("velocity", "acceleration")
        ]
        line = element_line(path, *hints, *[("joint", "name", n) for n in named])
        raise RetempoError(f"{path}:{line}: {exc}") from None
    from_file = control_rate is None
    if control_rate is None:
        control_rate = _numeric(mujoco, model, "control_rate") or 1.0 / float(model.opt.timestep)
    if from_file and not (math.isfinite(control_rate) and control_rate > 0):
        line = element_line(path, ("numeric", "name", "control_rate"), ("option", "timestep", None))
        raise RetempoError(
            f"{path}:{line}: control rate {control_rate!r} Hz (from <numeric name='control_rate'>"
            " or 1 / <option timestep>) must be > 0 and finite"
        )
    if rest_pose is None:
        kid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "home")
        if kid >= 0:
            rest_pose = np.clip(model.key_qpos[kid][qadr], limits.lower, limits.upper)
            if not np.all(np.isfinite(rest_pose)):
                line = element_line(path, ("key", "name", "home"))
                raise RetempoError(f"{path}:{line}: keyframe 'home' has a non-finite qpos")
    metadata: dict[str, Any] = {
        "source": str(path),
        "limits_from": "the MJCF's joint ranges and velocity_limit:/acceleration_limit: numerics",
        "control_rate_from": "given" if not from_file else "the MJCF (control_rate or timestep)",
    }
    if upper_body is None or segments is None:
        found_upper, found_segments, metadata["roles"] = default_roles(model, joints, path.stem)
        upper_body = found_upper if upper_body is None else upper_body
        segments = found_segments if segments is None else segments
    return Robot(
        name or path.stem,
        joints,
        limits,
        upper_body=upper_body,
        control_rate=control_rate,
        segments=segments,
        rest_pose=rest_pose,
        mjcf_path=path,
        metadata=metadata,
    )
