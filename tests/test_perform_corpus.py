"""The online performer on real CMU mocap (../shared/data/cmu), retargeted to
HRP-2 and fed the take's own beats (and a +-20 % tempo ramp): it always
dances (RMS joint velocity at least half the offline result's at the same
tempo, no pose held for more than 2 beats unless the offline result holds
one), and the limits hold on a grid 16x denser than the control rate.
Skips when the shared data is absent."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import retempo
from retempo.batch import longest_hold
from retempo.perform import Performer

TAKES = {
    "05_05": ("05", None),
    "05_09": ("05", None),
    "05_10": ("05", None),
    "60_02": ("60", 60.0),
    "61_03": ("61", 60.0),
}


@functools.cache
def _take(root: str, name: str):
    skeleton, fps = TAKES[name]
    cmu = f"{root}/data/cmu"
    motion = retempo.load_motion(f"{cmu}/{name}.amc", f"{cmu}/{skeleton}.asf", fps=fps)
    robot = retempo.load_robot("hrp2")
    return retempo.retarget(motion, robot), retempo.beats.from_motion(motion), robot


@pytest.mark.parametrize("ramp", [0.0, 0.2], ids=["own-beats", "ramp20"])
@pytest.mark.parametrize("name", list(TAKES))
def test_performer_dances_the_corpus(shared, name, ramp):
    traj, grid, robot = _take(str(shared), name)
    heard = np.asarray(grid.times, dtype=float)
    if ramp:
        d = np.diff(heard) / np.linspace(1.0 - ramp, 1.0 + ramp, heard.size - 1)
        heard = np.concatenate([[heard[0]], heard[0] + np.cumsum(d)])
    p = Performer(traj, grid, robot=robot)
    rows = list(p.stream(heard))
    t_end = rows[-1][0]
    lim = p.limits
    # limits on a grid 16x denser than the control rate, over the whole performance
    t = np.arange(heard[0], t_end, 1.0 / (16 * p.rate))
    q, v = p.sample(t)
    assert np.all(q <= lim.upper + 1e-9) and np.all(q >= lim.lower - 1e-9)
    ratio = np.abs(v) / lim.velocity
    assert ratio.max() <= 1 + 1e-6, (
        f"velocity {ratio.max():.6f} x limit at {t[ratio.max(1).argmax()]}"
    )
    # it dances: against the offline result at the same tempo
    try:
        offline = retempo.scale(traj, grid, target_beats=heard, robot=robot)
    except retempo.InfeasibleError:
        offline = retempo.scale(traj, grid, target_beats=heard, robot=robot, policy="clamp")
    to = offline.trajectory.times
    vo = offline.evaluate(to, 1)[:, p._cols]
    dancing = (t >= heard[p.count_in]) & (t <= heard[-1])
    rms, rms_offline = np.sqrt(np.mean(v[dancing] ** 2)), np.sqrt(np.mean(vo**2))
    assert rms >= 0.5 * rms_offline, (rms, rms_offline)
    beat = float(np.mean(np.diff(heard)))
    held = longest_hold(t[dancing], v[dancing], lim.velocity) / beat
    held_offline = longest_hold(to, vo, lim.velocity) / beat
    assert held <= max(2.0, held_offline), f"held a pose for {held:.2f} beats"
    stops = [e["reason"] for e in p.log if e["kind"] == "stop"]
    assert stops in (["motion ended"], ["beats stopped"]), stops


def test_looped_take_dances_to_the_end_of_the_song(shared):
    """05_09 (19 beats) to a 14 s song at 128 BPM: without ``loop`` the motion
    ends (and says so); with it the robot dances until the beats stop."""
    traj, grid, robot = _take(str(shared), "05_09")
    heard = 0.4 + 60.0 / 128.0 * np.arange(30)
    once = Performer(traj, grid, robot=robot)
    rows = list(once.stream(heard))
    assert [e["reason"] for e in once.log if e["kind"] == "stop"] == ["motion ended"]
    p = Performer(traj, grid, robot=robot, loop=True)
    rows = list(p.stream(heard))
    stops = [e for e in p.log if e["kind"] == "stop"]
    assert [e["reason"] for e in stops] == ["beats stopped"] and stops[0]["time"] >= heard[-1]
    t = np.arange(heard[0], rows[-1][0], 1.0 / (16 * p.rate))
    q, v = p.sample(t)
    lim = p.limits
    assert np.all(q <= lim.upper + 1e-9) and np.all(q >= lim.lower - 1e-9)
    assert (np.abs(v) / lim.velocity).max() <= 1 + 1e-6
    dancing = (t >= heard[2]) & (t <= heard[-1])
    assert longest_hold(t[dancing], v[dancing], lim.velocity) <= 2 * 60.0 / 128.0
    moving = t[np.abs(v).max(axis=1) > 1e-3]
    assert moving[-1] >= heard[-1]


def test_a_plan_with_eased_timing_is_played_only_where_verified(shared):
    """05_17 on HRP-4C under a +-20 % ramp: a beat far from its prediction
    gets a plan whose timing is eased, which once started after the moment
    the transition into it began, so the robot played the plan where the
    kernel had not checked it (8.5 mrad beyond CHEST_Y's limit). Then, paused
    after the last beat, it never said that the beats had stopped."""
    cmu = shared / "data" / "cmu"
    motion = retempo.load_motion(cmu / "05_17.amc", cmu / "05.asf", fps=120)
    robot = retempo.load_robot(shared / "robots" / "hrp4c" / "HRP4Cmain.urdf")
    traj, grid = retempo.retarget(motion, robot), retempo.beats.from_motion(motion)
    t = np.asarray(grid.times, dtype=float)
    heard = np.concatenate(
        [[t[0]], t[0] + np.cumsum(np.diff(t) / np.linspace(0.8, 1.2, t.size - 1))]
    )
    p = Performer(traj, grid, robot=robot)
    rows = list(p.stream(heard))
    tt = np.arange(heard[0], rows[-1][0], 1.0 / (16 * p.rate))
    q, v = p.sample(tt)
    lim = p.limits
    assert np.all(q <= lim.upper + 1e-9) and np.all(q >= lim.lower - 1e-9)
    assert (np.abs(v) / lim.velocity).max() <= 1 + 1e-6
    stops = [e["reason"] for e in p.log if e["kind"] == "stop"]
    assert stops in (["motion ended"], ["beats stopped"]), stops
    assert rows[-1][0] < heard[-1] + 10 * float(np.mean(np.diff(heard)))
