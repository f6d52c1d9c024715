"""Pictures of the paper: Fig. 3 (mean trajectories per layer count), Fig. 4
(variance sequences with keyposes) and Fig. 8 (angle and velocity of one joint
for several trajectories, with joint limits).

matplotlib is an optional dependency (``pip install 'retempo[plot]'``); this
module imports it only when a figure is drawn. Figures are plain
:class:`matplotlib.figure.Figure` objects, not pyplot figures: nothing needs a
display, saving uses the Agg renderer, and no global pyplot state leaks. To
draw into your own (e.g. pyplot) figure, pass ``ax=``.

``takes`` are what :func:`retempo.analysis.align_takes` accepts: a list of
``(angles, frame_times, BeatGrid)`` or objects with ``.positions``, ``.times``
and ``.beats`` such as :class:`retempo.examples.SyntheticDance`. They are
grouped by tempo like the ``"variance-minima"`` keypose detector does.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import analysis
from ._validate import FloatArray, as_float_array, check_finite, int_at_least
from .errors import RetempoError
from .keyposes import Keyposes, detect, group_labels
from .trajectory import atomic_write

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["angles_velocity", "fig3", "fig4", "fig8", "save"]

# Paper colours: original green, 1.2x yellow, 1.5x light blue, all takes blue
# (darkened where the paper's shade is unreadable on white).
GROUP_COLORS = ("#009e73", "#d4a800", "#56b4e9", "#e69f00", "#cc79a7", "#d55e00", "#7f7f7f")
ALL_TAKES_COLOR = "#0030c0"
# Fig. 8: original red, ours blue, baselines green and on.
TRAJECTORY_COLORS = ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b")
FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}
_COMPONENT_STYLES = ("-", "--", ":", "-.")


def figure_class() -> Any:
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise RetempoError(
            f"retempo.plot needs matplotlib ({exc}); install it with: pip install 'retempo[plot]'"
        ) from None
    return Figure


def _new_axes(n: int, ax: Any, width: float, height: float, name: str = "ax") -> list[Axes]:
    """``n`` stacked axes sharing x, or the caller's ``ax`` (one Axes or ``n``)."""
    figure_cls = figure_class()
    if ax is None:
        fig = figure_cls(figsize=(width, height * n), layout="constrained")
        return list(np.atleast_1d(fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]))
    axes = list(ax) if isinstance(ax, (Sequence, np.ndarray)) else [ax]
    if len(axes) != n or not all(hasattr(a, "plot") and hasattr(a, "figure") for a in axes):
        raise RetempoError(f"{name}: expected {n} matplotlib Axes, got {ax!r}")
    return axes


def _root_figure(ax: Axes) -> Figure:
    fig: Any = ax.figure
    # Axes of a SubFigure: the root Figure is the one that saves.
    while not isinstance(fig, figure_class()):
        fig = fig.figure
    return fig  # type: ignore[no-any-return]


def save(fig: Figure, path: str | Path, *, dpi: float = 150) -> None:
    """Save ``fig`` atomically (temp file + rename); the format comes from the
    suffix of ``path``: ``.png``, ``.pdf`` or ``.svg``."""
    p = Path(path)
    fmt = FORMATS.get(p.suffix.lower())
    if fmt is None:
        raise RetempoError(
            f"path: {str(p)!r} must end in one of {', '.join(FORMATS)} (the image format)"
        )
    if not p.parent.is_dir():
        raise RetempoError(f"path: directory {str(p.parent)!r} of {str(p)!r} does not exist")
    atomic_write(p, lambda fh: fig.savefig(fh, format=fmt, dpi=dpi))


def _finish(fig: Figure, path: str | Path | None) -> Figure:
    if path is not None:
        save(fig, path)
    return fig


# -- takes and groups -----------------------------------------------------------------


def _grid_of(take: Any) -> Any:
    return take[2] if isinstance(take, (tuple, list)) else take.beats


def _joint_names(takes: Any, joint_names: Sequence[str] | None) -> list[str] | None:
    if joint_names is not None:
        return [str(n) for n in joint_names]
    names = getattr(takes[0], "joint_names", None)
    return None if names is None else [str(n) for n in names]


def _joint_index(joint: Any, names: Sequence[str] | None, n_joints: int) -> int:
    if isinstance(joint, str):
        if names is None:
            raise RetempoError(
                f"joint: {joint!r} is a name but the takes carry no joint names; "
                f"pass joint_names= or an index"
            )
        if joint not in names:
            raise RetempoError(f"joint: no joint {joint!r}; known joints: {', '.join(names)}")
        return list(names).index(joint)
    if isinstance(joint, bool) or not isinstance(joint, (int, np.integer)):
        raise RetempoError(f"joint: expected a joint name or index, got {joint!r}")
    if not -n_joints <= joint < n_joints:
        raise RetempoError(f"joint: index {joint} is out of range for {n_joints} joints")
    return int(joint) % n_joints


def _joint_label(j: int, names: Sequence[str] | None) -> str:
    return names[j] if names is not None and j < len(names) else f"joint {j}"


def _groups(takes: Any, groups: Any) -> list[tuple[str, list[int]]]:
    """``(legend label, member indices)`` per group, slowest tempo first."""
    labels = group_labels(takes, groups)
    members = {lab: [i for i, x in enumerate(labels) if x == lab] for lab in dict.fromkeys(labels)}
    bpm = {lab: float(np.mean([_grid_of(takes[i]).bpm() for i in m])) for lab, m in members.items()}
    order = sorted(members, key=lambda lab: bpm[lab])
    base = bpm[order[0]]
    out = []
    for k, lab in enumerate(order):
        n = len(members[lab])
        size = f"{n} take{'s' if n != 1 else ''}"
        if groups is not None:
            text = f"{lab} ({bpm[lab]:.4g} BPM, {size})"
        elif k == 0:
            text = f"original ({bpm[lab]:.4g} BPM, {size})"
        else:
            text = f"{bpm[lab] / base:.3g}x faster ({bpm[lab]:.4g} BPM, {size})"
        out.append((text, members[lab]))
    return out


def _group_color(k: int) -> str:
    return GROUP_COLORS[k % len(GROUP_COLORS)]


# -- Fig. 3 -----------------------------------------------------------------------------


def fig3(
    takes: Any,
    joint: str | int = 0,
    dim: int | None = None,
    layers: Sequence[int] = (1, 2, 3),
    samples_per_beat: int = 32,
    *,
    groups: Any = None,
    joint_names: Sequence[str] | None = None,
    ax: Any = None,
    path: str | Path | None = None,
) -> Figure:
    """Fig. 3: the mean trajectory of one joint per tempo group, reconstructed
    from hierarchical B-splines with 1, 2, 3, ... layers (one subplot each).

    Every take is decomposed with knots on its own beats
    (:func:`retempo.analysis.reconstruct_takes` with ``levels`` = the layer
    count), so takes at different tempi share the beat axis; the lines are the
    means over the takes of each group. Fine layers carry the detail that fades
    as the tempo rises (Insight 1), so the groups drift apart as layers are added.

    Args:
        takes: List of takes (see the module docstring); at least one.
        joint: Joint name (needs names on the takes or ``joint_names=``) or index.
        dim: Component of a multi-dimensional angle (e.g. 0..2 of the log-space
            angle); ``None`` draws every component (line styles ``-``, ``--``, ``:``).
        layers: Layer counts, one subplot each.
        samples_per_beat: Samples per beat of the common beat axis.
        groups: One label per take instead of grouping by tempo.
        joint_names: Names of the joints, when the takes carry none.
        ax: Axes to draw into, one per layer count (default: a new figure).
        path: Save the figure here (``.png``, ``.pdf``, ``.svg``), atomically.

    Returns:
        The :class:`matplotlib.figure.Figure`. Angles are in [rad] (a log-space
        component is half a rotation angle times an axis component, also [rad]).
    """
    figure_class()  # fail before the work when matplotlib is missing
    counts = list(layers) if isinstance(layers, (Sequence, np.ndarray)) else [layers]
    if not counts:
        raise RetempoError("layers: need at least one layer count")
    counts = [int_at_least(f"layers[{i}]", c, 1) for i, c in enumerate(counts)]
    recon = [
        analysis.reconstruct_takes(takes, c, samples_per_beat, return_beats=True) for c in counts
    ]
    _, u = recon[0]
    n_joints, n_dim = recon[0][0].shape[2:]
    names = _joint_names(takes, joint_names)
    j = _joint_index(joint, names, n_joints)
    if dim is None:
        dims = list(range(n_dim))
    else:
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)):
            raise RetempoError(f"dim: expected an integer component index, got {dim!r}")
        if not 0 <= dim < n_dim:
            raise RetempoError(f"dim: component {dim} is out of range for {n_dim}-D angles")
        dims = [int(dim)]
    grouped = _groups(takes, groups)

    axes = _new_axes(len(counts), ax, 9.0, 2.4)
    for k, (count, (aligned, _), a) in enumerate(zip(counts, recon, axes, strict=True)):
        for g, (text, members) in enumerate(grouped):
            mean = aligned[members, :, j, :].mean(axis=0)
            for d in dims:
                comp = "xyz"[d] if n_dim == 3 else str(d)
                label = text if n_dim == 1 or len(dims) == 1 else f"{text}, {comp}"
                style = _COMPONENT_STYLES[d % len(_COMPONENT_STYLES)] if len(dims) > 1 else "-"
                a.plot(u, mean[:, d], style, color=_group_color(g), lw=1.6, label=label)
        panel = chr(ord("a") + k) if k < 26 else str(k)
        layer_text = (
            f"{count}-layer hierarchical B-spline" if count > 1 else "single-layer B-spline"
        )
        a.set_title(f"({panel}) mean motion, {layer_text}", fontsize=10, loc="left")
        if n_dim == 1:
            a.set_ylabel("angle [rad]")
        else:
            if len(dims) == 1:
                which = "xyz"[dims[0]] if n_dim == 3 else f"component {dims[0]}"
                a.set_ylabel(f"log-space {which} [rad]")
            else:
                a.set_ylabel("log-space angle [rad]")
        a.grid(True, alpha=0.3)
        a.set_xlim(float(u[0]), float(u[-1]))
    axes[-1].set_xlabel("beat")
    axes[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig = _root_figure(axes[0])
    if ax is None:
        fig.suptitle(f"Fig. 3: mean trajectory of {_joint_label(j, names)} by tempo")
    return _finish(fig, path)


# -- Fig. 4 -----------------------------------------------------------------------------


def _keypose_beats(found: Any, takes: Any) -> FloatArray:
    if isinstance(found, Keyposes):
        if found.beats is not None:
            return np.asarray(found.beats, dtype=float)
        return np.atleast_1d(np.asarray(_grid_of(takes[0]).to_beats(found.times), dtype=float))
    b = as_float_array("keyposes", found, (0, 1)).reshape(-1)
    check_finite("keyposes", b)
    return b


def _mark_keyposes(a: Any, kb: FloatArray, key_label: str, reference: Any) -> None:
    """Fig. 4's keyposes on axes ``a``: dashed lines (``gid="keypose"``) with
    pointers along the top, and ``reference`` keyposes as ticks at the bottom."""
    for i, b in enumerate(kb):
        a.axvline(
            float(b),
            color="0.25",
            ls="--",
            lw=0.9,
            gid="keypose",
            label=key_label if i == 0 else "_nolegend_",
        )
    if len(kb):
        # Pointers along the top edge: the curves are near 0 at keyposes.
        a.plot(
            kb,
            np.ones_like(kb),
            "v",
            color="black",
            ms=7,
            clip_on=False,
            transform=a.get_xaxis_transform(),
            gid="keypose-marker",
            label="_nolegend_",
        )
    if reference is not None:
        ref = as_float_array("reference", reference, (0, 1)).reshape(-1)
        check_finite("reference", ref)
        a.plot(
            ref,
            np.zeros_like(ref),
            "^",
            color="#d55e00",
            ms=8,
            clip_on=False,
            transform=a.get_xaxis_transform(),
            gid="reference",
            label=f"reference keyposes ({len(ref)})",
        )


def fig4(
    takes: Any,
    keyposes: Any = None,
    *,
    joint: str | int | None = None,
    levels: int = 5,
    samples_per_beat: int = 32,
    groups: Any = None,
    reference: Any = None,
    joint_names: Sequence[str] | None = None,
    logy: bool = False,
    ax: Any = None,
    path: str | Path | None = None,
    **detector_options: Any,
) -> Figure:
    """Fig. 4: variance sequences (Eq. 9) per tempo group and over all takes
    (blue), with the keyposes marked by vertical dashed lines and triangles at the top.

    The takes are reconstructed with a ``levels``-layer hierarchical B-spline
    on their beats and the variance is taken across takes, as the
    ``"variance-minima"`` detector does; keyposes are the common local minima.

    Args:
        takes: List of takes (see the module docstring); at least two.
        keyposes: A :class:`retempo.Keyposes`, or keypose beat parameters, or
            ``None`` to run ``retempo.keyposes.detect(takes, "variance-minima")``
            with ``levels``, ``samples_per_beat``, ``groups`` and
            ``detector_options``. Pass ``[]`` to mark none.
        joint: Variance of one joint (name or index); default the sum over all
            joints, which is what the detector minimises.
        levels: Layers of the hierarchical B-spline (the paper uses 5).
        samples_per_beat: Samples per beat of the common beat axis.
        groups: One label per take instead of grouping by tempo.
        reference: Beat parameters of reference keyposes (e.g. chosen by dance
            masters, or the ground truth of a synthetic dance), drawn as ticks
            under the curves.
        joint_names: Names of the joints, when the takes carry none.
        logy: Logarithmic variance axis.
        ax: Axes to draw into (default: a new figure).
        path: Save the figure here (``.png``, ``.pdf``, ``.svg``), atomically.

    Returns:
        The :class:`matplotlib.figure.Figure`; the keypose lines have
        ``gid="keypose"``, the x axis is in beats, the variance is unitless.
    """
    figure_class()  # fail before the work when matplotlib is missing
    aligned, u = analysis.reconstruct_takes(takes, levels, samples_per_beat, return_beats=True)
    if aligned.shape[0] < 2:
        raise RetempoError("takes: a variance needs at least 2 takes")
    names = _joint_names(takes, joint_names)
    if joint is None:
        j = None
        what = "all joints (summed)"
    else:
        j = _joint_index(joint, names, aligned.shape[2])
        what = _joint_label(j, names)

    def variance(members: Any) -> FloatArray:
        v = analysis.mean_variance(aligned[members])[1]
        return v.sum(axis=1) if j is None else v[:, j]

    if keyposes is None:
        found = detect(
            takes,
            method="variance-minima",
            levels=levels,
            samples_per_beat=samples_per_beat,
            groups=groups,
            **detector_options,
        )
        kb = _keypose_beats(found, takes)
        key_label = f"keyposes ({len(kb)}, common minima)"
    else:
        kb = _keypose_beats(keyposes, takes)
        key_label = f"keyposes ({len(kb)})"

    a = _new_axes(1, ax, 10.0, 3.6)[0]
    for g, (text, members) in enumerate(_groups(takes, groups)):
        if len(members) >= 2:
            a.plot(u, variance(members), color=_group_color(g), lw=1.3, label=text)
    var_all = variance(np.arange(aligned.shape[0]))
    n = aligned.shape[0]
    a.plot(u, var_all, color=ALL_TAKES_COLOR, lw=2.0, label=f"all takes ({n})")
    _mark_keyposes(a, kb, key_label, reference)
    if logy:
        a.set_yscale("log")
    else:
        a.set_ylim(bottom=0.0)
    a.set_xlim(float(u[0]), float(u[-1]))
    a.set_xlabel("beat")
    a.set_ylabel("variance (Eq. 9)")
    a.set_title(
        f"Fig. 4: variance across takes of {what}, {levels}-layer reconstruction",
        fontsize=10,
        loc="left",
        pad=12,
    )
    a.grid(True, alpha=0.3)
    a.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return _finish(_root_figure(a), path)


# -- Fig. 8 -----------------------------------------------------------------------------


def _series(item: Any, joint: Any, i: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(times [s], angle [rad], velocity [rad/s])`` of ``joint`` in ``item``."""
    where = f"trajectories[{i}]"
    velocity = None
    if isinstance(item, (tuple, list)) and len(item) == 2:
        times, values = item
        q = as_float_array(f"{where} values", values, (1, 2))
        if q.ndim == 2:
            q = q[:, _joint_index(joint, None, q.shape[1])]
    elif hasattr(item, "times") and hasattr(item, "positions"):
        times = item.times
        pos = item.positions() if callable(item.positions) else item.positions
        p = as_float_array(f"{where} positions", pos, 2)
        names = getattr(item, "joint_names", None)
        try:
            j = _joint_index(joint, None if names is None else list(names), p.shape[1])
        except RetempoError as exc:
            raise RetempoError(f"{where}: {exc}") from None
        q = p[:, j]
        vel = getattr(item, "velocities", None)
        if vel is not None:
            v = as_float_array(f"{where} velocities", vel() if callable(vel) else vel, 2)
            if v.shape == p.shape:
                velocity = v[:, j]
    else:
        raise RetempoError(
            f"{where}: expected a joint trajectory (.times, .positions, .joint_names) "
            f"or (times, values), got {type(item).__name__}"
        )
    t = as_float_array(f"{where} times", times, 1)
    if t.shape[0] != q.shape[0] or t.shape[0] < 2:
        raise RetempoError(
            f"{where}: need matching times and values with >= 2 frames, "
            f"got {t.shape[0]} times and {q.shape[0]} values"
        )
    check_finite(f"{where} times", t)
    check_finite(f"{where} values", q)
    if (np.diff(t) <= 0).any():
        raise RetempoError(f"{where} times: must increase strictly")
    if velocity is None:
        velocity = np.gradient(q, t)
    return t, q, velocity


def _limit_values(limits: Any, joint: Any) -> tuple[list[float], list[float]]:
    """Position limits [rad] and velocity limits [rad/s] to draw."""
    if limits is None:
        return [], []
    if hasattr(limits, "lower") and hasattr(limits, "upper") and hasattr(limits, "velocity"):
        names = list(getattr(limits, "names", []))
        j = _joint_index(joint, names, len(names)) if names else limits.index(joint)
        lo, hi, vel = float(limits.lower[j]), float(limits.upper[j]), float(limits.velocity[j])
        pos = [x for x in (lo, hi) if np.isfinite(x)]
        return pos, [-vel, vel]
    if isinstance(limits, dict):
        unknown = set(limits) - {"lower", "upper", "velocity"}
        if unknown:
            raise RetempoError(
                f"limits: unknown keys {sorted(unknown)}; use 'lower', 'upper' [rad] "
                f"and 'velocity' [rad/s]"
            )
        pos = [float(limits[k]) for k in ("lower", "upper") if limits.get(k) is not None]
        v = limits.get("velocity")
        vels = [] if v is None else [-abs(float(v)), abs(float(v))]
        if not all(np.isfinite(x) for x in pos + vels):
            raise RetempoError(f"limits: values must be finite numbers, got {limits!r}")
        return pos, vels
    raise RetempoError(
        f"limits: expected a JointLimits or a dict with 'lower', 'upper', 'velocity', "
        f"got {type(limits).__name__}"
    )


def fig8(
    trajectories: Sequence[Any],
    labels: Sequence[str],
    joint: str | int,
    limits: Any = None,
    path: str | Path | None = None,
    *,
    colors: Sequence[str] | None = None,
    title: str | None = None,
    ax: Any = None,
) -> Figure:
    """Fig. 8: (a) joint angle [rad] and (b) joint angular velocity [rad/s] of
    one joint over time [s], one line per trajectory.

    Args:
        trajectories: Joint trajectories (objects with ``.times`` [s],
            ``.positions`` [rad] (frames, joints) and ``.joint_names``, e.g.
            :class:`retempo.JointTrajectory`), or ``(times, values)`` pairs whose
            values are the joint's angles (1-D) or all joints (2-D, ``joint`` an
            index). Velocities come from ``.velocities`` when present, else
            from central differences.
        labels: One legend label per trajectory (e.g. original, ours, baseline).
        joint: Joint name (or index).
        limits: A :class:`retempo.JointLimits` (position range and velocity
            limit of ``joint`` are drawn), or a dict with any of ``lower``,
            ``upper`` [rad] and ``velocity`` [rad/s]. Limit lines have
            ``gid="limit"``.
        path: Save the figure here (``.png``, ``.pdf``, ``.svg``), atomically.
        colors: Line colours; default red, blue, green, ... (the paper's
            original red, ours blue, Pollard et al. green).
        title: Figure title; default names the joint.
        ax: Two Axes to draw into (angle, velocity); default a new figure.

    Returns:
        The :class:`matplotlib.figure.Figure`.
    """
    figure_class()  # fail before the work when matplotlib is missing
    if isinstance(trajectories, (str, bytes)) or not isinstance(trajectories, Sequence):
        raise RetempoError("trajectories: expected a list of trajectories")
    if len(trajectories) == 0:
        raise RetempoError("trajectories: need at least one trajectory")
    labels = [labels] if isinstance(labels, str) else list(labels)
    if len(labels) != len(trajectories):
        raise RetempoError(
            f"labels: has {len(labels)} labels but there are {len(trajectories)} trajectories"
        )
    palette = list(colors) if colors is not None else list(TRAJECTORY_COLORS)
    if not palette:
        raise RetempoError("colors: need at least one colour")
    series = [_series(item, joint, i) for i, item in enumerate(trajectories)]
    pos_limits, vel_limits = _limit_values(limits, joint)

    a_pos, a_vel = _new_axes(2, ax, 10.0, 2.8)
    for k, ((t, q, v), label) in enumerate(zip(series, labels, strict=True)):
        color = palette[k % len(palette)]
        a_pos.plot(t, q, color=color, lw=1.4, label=str(label))
        a_vel.plot(t, v, color=color, lw=1.4, label=str(label))
    for a, values, text in (
        (a_pos, pos_limits, "position limit"),
        (a_vel, vel_limits, "velocity limit"),
    ):
        for i, y in enumerate(values):
            a.axhline(
                y,
                color="black",
                ls="--",
                lw=1.0,
                gid="limit",
                label=f"{text}s" if i == 0 else "_nolegend_",
            )
    name = joint if isinstance(joint, str) else f"joint {joint}"
    a_pos.set_title(f"(a) joint angle of {name}", fontsize=10, loc="left")
    a_vel.set_title(f"(b) joint angular velocity of {name}", fontsize=10, loc="left")
    a_pos.set_ylabel("angle [rad]")
    a_vel.set_ylabel("angular velocity [rad/s]")
    a_vel.set_xlabel("time [s]")
    lo = min(float(t[0]) for t, _, _ in series)
    hi = max(float(t[-1]) for t, _, _ in series)
    for a in (a_pos, a_vel):
        a.grid(True, alpha=0.3)
        a.set_xlim(lo, hi)
    for a in (a_pos, a_vel):
        handles, texts = a.get_legend_handles_labels()
        if a is a_vel:
            # The trajectories are already in the upper legend.
            keep = [i for i, h in enumerate(handles) if h.get_gid() == "limit"]
            handles, texts = [handles[i] for i in keep], [texts[i] for i in keep]
        if handles:
            a.legend(
                handles,
                texts,
                fontsize=8,
                loc="upper left",
                bbox_to_anchor=(1.01, 1.0),
                frameon=False,
            )
    fig = _root_figure(a_pos)
    if ax is None:
        fig.suptitle(title if title is not None else f"Fig. 8: {name}")
    return _finish(fig, path)


angles_velocity = fig8
"""Alias of :func:`fig8`."""


# -- robots ---------------------------------------------------------------------------


def robot_sketch(robot: Any, *, path: str | Path | None = None) -> Figure:
    """The robot in its rest pose, from the front and from the side: every
    body's origin joined to its parent's (grey), and the segments retargeting
    uses drawn thick and named (``retempo robots --check ROBOT --png FILE``)."""
    from ._optional import import_mujoco

    mujoco = import_mujoco()
    model = robot.model()
    data = mujoco.MjData(model)
    qpos = np.array(model.qpos0)
    for j, name in enumerate(robot.joint_names):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid >= 0:
            qpos[model.jnt_qposadr[jid]] = robot.rest_pose[j]
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    pos = np.array(data.xpos)
    fig = figure_class()(figsize=(9, 6), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, (h, label) in zip(axes, ((1, "y (left) [m]"), (0, "x (forward) [m]")), strict=True):
        for b in range(2, model.nbody):
            p = int(model.body_parentid[b])
            ax.plot(pos[[p, b], h], pos[[p, b], 2], color="0.7", lw=1)
        for k, (seg, (a, b)) in enumerate(sorted(robot.segments.items())):
            ia = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, a)
            ib = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b)
            if ia < 0 or ib < 0:
                continue
            color = TRAJECTORY_COLORS[k % len(TRAJECTORY_COLORS)]
            ax.plot(pos[[ia, ib], h], pos[[ia, ib], 2], color=color, lw=4, label=seg)
            ax.plot(pos[[ia, ib], h], pos[[ia, ib], 2], "o", color=color, ms=4)
        ax.set_aspect("equal")
        ax.set_xlabel(label)
        ax.set_ylabel("z (up) [m]")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{robot.name}: rest pose, front")
    axes[1].set_title("side")
    axes[1].legend(loc="best", fontsize=8)
    return _finish(fig, path)
