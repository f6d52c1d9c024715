"""The plugin kinds are real (issue 17, item 4): `scale` and the `Performer`
take a limit policy and a keypose detector by name, and `retempo scale`
takes them, and a beat source, as flags; all route through the registry."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

import retempo
from retempo import plugins
from retempo.cli import main
from retempo.examples import robot_dance
from retempo.keyposes import Keyposes
from retempo.perform import Performer


class EveryTwoBeats:
    """A keypose detector and a beat source from a plugin: what users write."""

    @retempo.hookimpl
    def register_keypose_detectors(self, register):
        def every_two_beats(data, *, beats=None, **_):
            _, times = data
            grid = beats.to_beats(times)
            kb = np.arange(np.ceil(grid[0]) + 1.0, np.floor(grid[-1]), 2.0)
            return Keyposes(beats.to_time(kb), kb, "every-two-beats")

        register("every-two-beats", every_two_beats)

    @retempo.hookimpl
    def register_beat_sources(self, register):
        def steady(motion):
            t = motion.times
            return retempo.BeatGrid.from_bpm(90.0, start=float(t[0]), duration=float(t[-1] - t[0]))

        register("steady-90", steady)


@pytest.fixture()
def plugin():
    name = plugins.register_plugin(EveryTwoBeats(), name="every-two-beats-test")
    yield name
    plugins.unregister_plugin(name)


@pytest.fixture(scope="module")
def hrp2():
    return retempo.load_robot("hrp2")


@pytest.fixture(scope="module")
def dance(hrp2):
    return robot_dance(hrp2, n_beats=10)


def test_scale_takes_the_limit_policy_by_name(hrp2, dance):
    traj, d = dance
    own = retempo.scale(traj, d.beats, speed=1.2, robot=hrp2)
    tight = retempo.scale(traj, d.beats, speed=1.2, robot=hrp2, limit_policy="margin")
    want = retempo.limits_for(hrp2, "margin").subset(tight.scaled_joints)
    assert np.all(want.velocity < retempo.limits_for(hrp2).subset(own.scaled_joints).velocity)
    # The result keeps the policy's tighter limits, which the default's need not.
    t = np.linspace(tight.trajectory.times[0], tight.trajectory.times[-1], 4001)
    cols = [tight.joint_names.index(n) for n in want.names]
    assert np.all(np.abs(tight.evaluate(t, 1)[:, cols]) <= want.velocity * (1 + 1e-9))
    with pytest.raises(retempo.RetempoError, match="no limit policy named 'nope'"):
        retempo.scale(traj, d.beats, speed=1.2, robot=hrp2, limit_policy="nope")
    lim = retempo.limits_for(hrp2).subset(own.scaled_joints)
    with pytest.raises(retempo.RetempoError, match="limit_policy"):
        retempo.scale(traj, d.beats, speed=1.2, limits=lim, limit_policy="margin")


def test_scale_and_performer_take_the_keypose_detector_by_name(plugin, hrp2, dance):
    traj, d = dance
    r = retempo.scale(traj, d.beats, speed=1.2, robot=hrp2, keypose_detector="every-two-beats")
    assert r.keypose_beats.size >= 3
    assert np.allclose(np.diff(r.keypose_beats), 2.0)
    default = retempo.scale(traj, d.beats, speed=1.2, robot=hrp2)
    assert not np.array_equal(default.keypose_beats, r.keypose_beats)
    p = Performer(traj, d.beats, robot=hrp2, keypose_detector="every-two-beats")
    assert np.array_equal(p.keypose_beats, r.keypose_beats)
    p = Performer(traj, d.beats, robot=hrp2, limit_policy="margin")
    assert np.allclose(
        p.limits.velocity, retempo.limits_for(hrp2, "margin").subset(p.scaled_joints).velocity
    )
    with pytest.raises(retempo.RetempoError, match="keyposes='auto' only"):
        retempo.scale(
            traj, d.beats, speed=1.2, robot=hrp2, keyposes=[2.0], keypose_detector="manual"
        )
    with pytest.raises(retempo.RetempoError, match="not one motion"):
        retempo.scale(traj, d.beats, speed=1.2, robot=hrp2, keypose_detector="variance-minima")


def test_the_command_line_routes_the_flags_through_the_registry(plugin, tmp_path, hrp2, dance):
    traj, d = dance
    path = tmp_path / "dance.npz"
    traj.save(path)
    out, report = tmp_path / "o.npz", tmp_path / "r.json"
    args = ["scale", str(path), "--robot", "hrp2", "--speed", "1.2", "-o", str(out)]
    result = CliRunner().invoke(
        main,
        [
            *args,
            "--report",
            str(report),
            "--limit-policy",
            "margin",
            "--keyposes",
            "every-two-beats",
            "--beats-from",
            "steady-90",
        ],
    )
    assert result.exit_code == 0, result.output
    scaled = retempo.JointTrajectory.load(out)
    # 90 BPM source beats at 1.2x: the output lasts the motion's beats at 108 BPM.
    grid = retempo.BeatGrid.from_bpm(
        90.0, start=float(traj.times[0]), duration=float(traj.times[-1] - traj.times[0])
    )
    played = np.floor(grid.to_beats(traj.times[-1])) - np.ceil(grid.to_beats(traj.times[0]))
    assert scaled.times[-1] - scaled.times[0] == pytest.approx(played * 60.0 / 108.0, abs=0.05)
    assert json.loads(report.read_text())["feasible"]
    for flag, value in (
        ("--limit-policy", "nope"),
        ("--keyposes", "nope"),
        ("--beats-from", "nope"),
    ):
        bad = tmp_path / f"bad{flag}.npz"
        result = CliRunner().invoke(main, [*args[:-1], str(bad), flag, value])
        assert result.exit_code == 1, result.output
        assert f"{flag}: no 'nope' is installed" in result.output
        assert not bad.exists()
