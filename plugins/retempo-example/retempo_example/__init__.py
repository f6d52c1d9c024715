"""A short retempo plugin, the code of the plugin cookbook (README.md).

It provides one thing of each kind that :func:`retempo.scale` picks by name:

- the limit policy ``"example-gentle"``: the robot's own limits at a share
  of their speed, with acceleration limits added where the model has none;
- the keypose detector ``"example-downbeats"``: the slowest moment of the
  motion near each bar's first beat;
- the beat source ``"example-steady"``: the motion's own beats
  (:func:`retempo.beats.from_motion`) straightened to one constant tempo.

Each is a plain function; the hooks register them under their names.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import retempo
from retempo.beats import BeatGrid, from_motion
from retempo.keyposes import Keyposes


def gentle(robot: retempo.Robot, speed: float = 0.8, ramp: float = 0.25) -> retempo.JointLimits:
    """The robot's limits at ``speed`` times their velocity, and accelerations
    of at most that velocity over ``ramp`` [s] (added where the model gives
    none, kept where it gives lower ones).

    Args:
        robot: The robot.
        speed: Share of each joint's velocity limit, in (0, 1].
        ramp: Time [s] to reach the velocity limit from rest at full acceleration.
    """
    if not 0.0 < speed <= 1.0:
        raise retempo.RetempoError(f"example-gentle: speed must be in (0, 1], got {speed!r}")
    if not ramp > 0.0:
        raise retempo.RetempoError(f"example-gentle: ramp must be > 0 s, got {ramp!r}")
    lim = robot.limits
    velocity = lim.velocity * speed
    acceleration = velocity / ramp
    if lim.acceleration is not None:
        acceleration = np.minimum(acceleration, lim.acceleration)
    return retempo.JointLimits(lim.names, lim.lower, lim.upper, velocity, acceleration)


def downbeats(data: Any, *, beats: BeatGrid | None = None, per_bar: int = 4) -> Keyposes:
    """One keypose per bar: the slowest moment of the motion within a quarter
    beat of each bar's first beat (beat 0, ``per_bar``, ...).

    Args:
        data: ``(values (frames, joints), frame_times [s])``, as
            :func:`retempo.keyposes.detect` passes one motion.
        beats: The motion's beat grid (required).
        per_bar: Beats per bar.
    """
    if beats is None:
        raise retempo.RetempoError("example-downbeats: needs the motion's beat grid (beats=)")
    values, times = (np.asarray(x, dtype=float) for x in data)
    speed = np.linalg.norm(np.gradient(values, times, axis=0).reshape(len(times), -1), axis=1)
    u = beats.to_beats(times)
    found = []
    for bar in np.arange(np.ceil(u[0] / per_bar) * per_bar, u[-1], per_bar):
        near = np.flatnonzero(np.abs(u - bar) <= 0.25)
        if near.size:
            found.append(near[np.argmin(speed[near])])
    i = np.asarray(found, dtype=int)
    return Keyposes(times[i], u[i], "example-downbeats", speed[i])


def steady(motion: Any) -> BeatGrid:
    """The motion's beats (:func:`retempo.beats.from_motion`) straightened to
    their least-squares constant tempo: for a dance known to keep one tempo."""
    grid = from_motion(motion)
    k = np.arange(grid.times.size, dtype=float)
    period, start = np.polyfit(k, grid.times, 1)
    return BeatGrid(start + period * k)


@retempo.hookimpl
def register_limit_policies(register: Any) -> None:
    register("example-gentle", gentle)


@retempo.hookimpl
def register_keypose_detectors(register: Any) -> None:
    register("example-downbeats", downbeats)


@retempo.hookimpl
def register_beat_sources(register: Any) -> None:
    register("example-steady", steady)
