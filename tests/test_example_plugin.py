"""plugins/retempo-example, the plugin cookbook: installed like any plugin,
each of its three kinds works through `scale` and `retempo scale`."""

from __future__ import annotations

import numpy as np
import pytest
import retempo_example as example  # installed by make, like every bundled plugin
from click.testing import CliRunner

import retempo
from retempo import plugins
from retempo.cli import main
from retempo.examples import robot_dance


@pytest.fixture(scope="module")
def hrp2():
    return retempo.load_robot("hrp2")


@pytest.fixture(scope="module")
def dance(hrp2):
    return robot_dance(hrp2, n_beats=12)


def test_it_registers_one_thing_of_each_kind():
    assert "example-gentle" in plugins.get("limit_policies")
    assert "example-downbeats" in plugins.get("keypose_detectors")
    assert "example-steady" in plugins.get("beat_sources")


def test_gentle_limits_hold_in_the_scaled_dance(hrp2, dance):
    traj, d = dance
    lim = retempo.limits_for(hrp2, "example-gentle", speed=0.7, ramp=0.5)
    assert np.allclose(lim.velocity, 0.7 * hrp2.limits.velocity)
    assert np.allclose(lim.acceleration, lim.velocity / 0.5)
    r = retempo.scale(traj, d.beats, speed=1.2, robot=hrp2, limit_policy="example-gentle")
    sub = retempo.limits_for(hrp2, "example-gentle").subset(r.scaled_joints)
    t = np.linspace(r.trajectory.times[0], r.trajectory.times[-1], 6001)
    cols = [r.joint_names.index(n) for n in sub.names]
    assert np.all(np.abs(r.evaluate(t, 1)[:, cols]) <= sub.velocity * (1 + 1e-9))
    assert np.all(np.abs(r.evaluate(t, 2)[:, cols]) <= sub.acceleration * (1 + 1e-6))
    with pytest.raises(retempo.RetempoError, match="example-gentle: speed"):
        retempo.limits_for(hrp2, "example-gentle", speed=1.5)


def test_downbeat_keyposes_are_kept_on_their_beats(hrp2, dance):
    traj, d = dance
    r = retempo.scale(traj, d.beats, speed=1.2, robot=hrp2, keypose_detector="example-downbeats")
    assert r.keypose_beats.size >= 2
    # One per bar, each within a quarter beat of the bar's first beat.
    bars = np.round(r.keypose_beats / 4.0) * 4.0
    assert np.all(np.abs(r.keypose_beats - bars) <= 0.25)
    assert np.unique(bars).size == bars.size
    assert r.report.keyposes_missed == []


def test_steady_beats_drive_the_command_line(tmp_path, hrp2, dance):
    traj, d = dance
    grid = example.steady(traj)
    assert np.allclose(np.diff(grid.times, 2), 0.0, atol=1e-9)  # one tempo
    path, out = tmp_path / "dance.npz", tmp_path / "out.npz"
    traj.save(path)
    result = CliRunner().invoke(
        main,
        [
            "scale",
            str(path),
            "--robot",
            "hrp2",
            "--speed",
            "1.2",
            "-o",
            str(out),
            "--limit-policy",
            "example-gentle",
            "--keyposes",
            "example-downbeats",
            "--beats-from",
            "example-steady",
        ],
    )
    assert result.exit_code == 0, result.output
    assert retempo.JointTrajectory.load(out).positions.shape[1] == len(hrp2.joint_names)
