"""The plugin registry: entry points, broken plugins, run-time registration."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
import textwrap
import warnings

import pytest

import retempo
from retempo import JointLimits, RetempoError, Robot, load_robot
from retempo import plugins as registry
from retempo.plugins import PluginWarning

TINY_MODULE = """
import retempo
from retempo import JointLimits, Robot


def tiny(**options):
    limits = JointLimits(["neck"], [-1.0], [1.0], [2.0])
    return Robot("{name}", ["neck"], limits, upper_body=["neck"], control_rate=50.0,
                 segments={{}}, metadata=options)


@retempo.hookimpl
def register_robots(register):
    register("{name}", tiny)
"""


@pytest.fixture
def fresh_registry(monkeypatch):
    """Plugins reloaded from scratch for the test and again afterwards."""
    monkeypatch.delenv("RETEMPO_LOAD_PLUGINS", raising=False)
    registry.reset()
    before = set(sys.modules)
    yield monkeypatch
    for name in set(sys.modules) - before:
        if name.startswith(("tiny_robot_", "broken_plugin_")):
            del sys.modules[name]
    monkeypatch.undo()
    registry.reset()


def write_dist(root, dist, entry_name, module, version="0.1"):
    """A minimal installed distribution: the metadata importlib.metadata reads."""
    info = root / f"{dist}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(f"[retempo]\n{entry_name} = {module}\n")


def toy_robot(name="toy") -> Robot:
    limits = JointLimits(["a"], [-1.0], [1.0], [1.0])
    return Robot(name, ["a"], limits, upper_body=["a"], control_rate=100, segments={})


def test_builtins_and_installed_plugins_are_listed(fresh_registry):
    infos = {p.name: p for p in registry.plugins()}
    assert infos["retempo.builtin.limits"].builtin
    assert sorted(infos["retempo.builtin.limits"].provides["limit_policies"]) == [
        "margin",
        "model",
        "override",
    ]
    if "jvrc1" in infos:
        assert not infos["jvrc1"].builtin
        assert infos["jvrc1"].provides["robots"] == ["jvrc1"]


def test_entry_point_plugin_is_found_and_a_broken_one_is_skipped(fresh_registry, tmp_path):
    (tmp_path / "tiny_robot_ep.py").write_text(TINY_MODULE.format(name="tiny_ep"))
    (tmp_path / "broken_plugin_ep.py").write_text("raise RuntimeError('this plugin is broken')\n")
    write_dist(tmp_path, "tiny_robot_ep", "tiny-ep", "tiny_robot_ep")
    write_dist(tmp_path, "broken_plugin_ep", "broken-ep", "broken_plugin_ep")
    fresh_registry.syspath_prepend(str(tmp_path))
    registry.reset()
    with pytest.warns(
        PluginWarning,
        match=r"plugin 'broken-ep' failed to load: RuntimeError: this plugin is broken",
    ):
        names = retempo.robots()
    assert "tiny_ep" in names
    robot = load_robot("tiny_ep", colour="blue")
    assert robot.name == "tiny_ep" and robot.metadata == {"colour": "blue"}
    infos = {p.name: p for p in registry.plugins()}
    assert infos["tiny-ep"].provides == {"robots": ["tiny_ep"]}
    assert "this plugin is broken" in infos["broken-ep"].error
    # Built-ins still work next to the broken plugin.
    assert "margin" in registry.get("limit_policies")


def test_plugin_package_installed_with_pip(fresh_registry, tmp_path):
    pytest.importorskip("setuptools")
    src = tmp_path / "src"
    (src / "tiny_robot_pip").mkdir(parents=True)
    (src / "tiny_robot_pip" / "__init__.py").write_text(TINY_MODULE.format(name="tiny_pip"))
    (src / "pyproject.toml").write_text(
        textwrap.dedent(
            """
            [build-system]
            requires = ["setuptools>=64"]
            build-backend = "setuptools.build_meta"

            [project]
            name = "tiny-robot-pip"
            version = "0.1.0"

            [project.entry-points.retempo]
            tiny-pip = "tiny_robot_pip"

            [tool.setuptools]
            packages = ["tiny_robot_pip"]
            """
        )
    )
    target = tmp_path / "site"
    # --target keeps the shared virtualenv untouched; --no-index keeps it offline.
    cmd = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation"]
    cmd += ["--no-index", "--target", str(target), str(src)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    if done.returncode != 0:
        pytest.skip(f"pip could not build the test plugin: {done.stderr[-500:]}")
    fresh_registry.syspath_prepend(str(target))
    registry.reset()
    assert "tiny_pip" in retempo.robots()
    assert load_robot("tiny_pip").joint_names == ("neck",)
    assert "tiny-pip" in [p.name for p in registry.plugins()]


def test_hook_that_raises_is_reported_and_others_still_register(fresh_registry):
    class Broken:
        @retempo.hookimpl
        def register_robots(self, register):
            raise KeyError("no model file")

    class Good:
        @retempo.hookimpl
        def register_robots(self, register):
            register("good_bot", lambda: toy_robot("good_bot"))

    registry.register_plugin(Broken(), name="broken-hook")
    registry.register_plugin(Good(), name="good-hook")
    with pytest.warns(PluginWarning, match="'broken-hook' failed in register_robots: KeyError"):
        names = retempo.robots()
    assert "good_bot" in names
    assert load_robot("good_bot").name == "good_bot"
    error = {p.name: p.error for p in registry.plugins()}["broken-hook"]
    assert "no model file" in error


def test_two_plugins_claiming_one_name(fresh_registry):
    class First:
        @retempo.hookimpl
        def register_robots(self, register):
            register("twin", lambda: toy_robot("twin"))

    class Second:
        @retempo.hookimpl
        def register_robots(self, register):
            register("twin", lambda: toy_robot("twin"))

    registry.register_plugin(First(), name="first-twin")
    registry.register_plugin(Second(), name="second-twin")
    with pytest.warns(
        PluginWarning,
        match="'twin' is registered by both '(first|second)-twin' and '(first|second)-twin'",
    ):
        assert "twin" in retempo.robots()


def test_register_and_unregister_per_test(fresh_registry):
    class Plugin:
        @retempo.hookimpl
        def register_robots(self, register):
            register("temp_bot", lambda: toy_robot("temp_bot"))

    name = registry.register_plugin(Plugin(), name="temp-plugin")
    assert "temp_bot" in retempo.robots()
    # pluggy's own ValueError today (RetempoError is a ValueError too).
    with pytest.raises(ValueError, match="already registered"):
        registry.register_plugin(Plugin(), name="temp-plugin")
    registry.unregister_plugin(name)
    assert "temp_bot" not in retempo.robots()
    with pytest.raises(RetempoError, match="no robot named 'temp_bot'"):
        load_robot("temp_bot")


def test_factory_errors_name_the_robot(fresh_registry):
    class Plugin:
        @retempo.hookimpl
        def register_robots(self, register):
            register("not_a_robot", lambda: "a string")
            register("strict_bot", lambda: toy_robot("strict_bot"))

    registry.register_plugin(Plugin(), name="odd-plugin")
    with pytest.raises(RetempoError, match="robot 'not_a_robot': its factory returned str"):
        load_robot("not_a_robot")
    with pytest.raises(RetempoError, match=r"robot 'strict_bot': bad options \['speed'\]"):
        load_robot("strict_bot", speed=2)


def test_load_plugins_env_restricts_entry_points(fresh_registry):
    fresh_registry.setenv("RETEMPO_LOAD_PLUGINS", "")
    registry.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PluginWarning)
        assert retempo.robots() == []
        assert "model" in registry.get("limit_policies")  # built-ins always load
    if "retempo_jvrc1" in sys.modules or _has_entry_point("jvrc1"):
        fresh_registry.setenv("RETEMPO_LOAD_PLUGINS", "jvrc1")
        registry.reset()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PluginWarning)
            assert retempo.robots() == ["jvrc1"]


def _has_entry_point(name: str) -> bool:
    from importlib.metadata import entry_points

    return any(ep.name == name for ep in entry_points(group="retempo"))


def test_unknown_kind():
    with pytest.raises(RetempoError, match="unknown plugin kind 'motors'"):
        registry.get("motors")


# -- isolation (issue 19) -------------------------------------------------------------------------

FUTURE_MODULE = (
    TINY_MODULE
    + """

@retempo.hookimpl
def register_motors(register):
    register("servo", object)
"""
)


def test_unknown_hook_is_reported_once_and_lookups_keep_working(fresh_registry, tmp_path):
    (tmp_path / "tiny_robot_future.py").write_text(FUTURE_MODULE.format(name="future_bot"))
    write_dist(tmp_path, "tiny_robot_future", "future-ep", "tiny_robot_future")
    fresh_registry.syspath_prepend(str(tmp_path))
    registry.reset()
    with pytest.warns(
        PluginWarning, match=r"'future-ep' implements unknown hook\(s\) register_motors"
    ):
        names = retempo.robots()
    # Its known hook still works, and so does everything else.
    assert "future_bot" in names
    assert load_robot("future_bot").name == "future_bot"
    assert "model" in registry.get("limit_policies")
    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginWarning)  # reported once, not at every lookup
        assert registry.lookup("limit_policies", "margin")
        assert load_robot("future_bot").joint_names == ("neck",)
    infos = {p.name: p for p in registry.plugins()}
    assert "register_motors" in infos["future-ep"].error
    assert infos["future-ep"].provides == {"robots": ["future_bot"]}


def test_unknown_hook_of_a_run_time_plugin_is_dropped(fresh_registry):
    class Future:
        @retempo.hookimpl
        def register_motors(self, register):
            register("servo", object)

        @retempo.hookimpl
        def register_robots(self, register):
            register("later_bot", lambda: toy_robot("later_bot"))

    with pytest.warns(PluginWarning, match="'future-obj' implements unknown hook"):
        registry.register_plugin(Future(), name="future-obj")
    assert load_robot("later_bot").name == "later_bot"
    assert "margin" in registry.get("limit_policies")


def test_optional_unknown_hook_is_silent(fresh_registry):
    class Optional:
        @retempo.hookimpl(optionalhook=True)
        def register_motors(self, register):
            raise AssertionError("never called")

    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginWarning)
        registry.register_plugin(Optional(), name="optional-hook")
        assert "model" in registry.get("limit_policies")


@pytest.mark.parametrize(
    ("body", "shown"),
    [
        ("import sys\nsys.exit(3)\n", "SystemExit: 3"),
        ("raise SystemExit('bye')\n", "SystemExit: bye"),
        ("raise KeyboardInterrupt('not the user')\n", "KeyboardInterrupt: not the user"),
    ],
)
def test_plugin_exiting_at_import_is_reported_and_the_host_carries_on(
    fresh_registry, tmp_path, body, shown
):
    (tmp_path / "broken_plugin_exit.py").write_text(body)
    (tmp_path / "tiny_robot_next.py").write_text(TINY_MODULE.format(name="next_bot"))
    write_dist(tmp_path, "broken_plugin_exit", "exit-ep", "broken_plugin_exit")
    write_dist(tmp_path, "tiny_robot_next", "next-ep", "tiny_robot_next")
    fresh_registry.syspath_prepend(str(tmp_path))
    registry.reset()
    with pytest.warns(PluginWarning, match=f"plugin 'exit-ep' failed to load: {shown}"):
        names = retempo.robots()
    assert "next_bot" in names
    assert "model" in registry.get("limit_policies")
    assert shown in {p.name: p for p in registry.plugins()}["exit-ep"].error


def test_plugin_exiting_in_a_hook_is_reported(fresh_registry):
    class Quitter:
        @retempo.hookimpl
        def register_robots(self, register):
            register("half_bot", lambda: toy_robot("half_bot"))
            raise SystemExit(2)

    registry.register_plugin(Quitter(), name="quitter")
    with pytest.warns(PluginWarning, match="'quitter' failed in register_robots: SystemExit: 2"):
        names = retempo.robots()
    assert "half_bot" in names  # what it registered before exiting stands
    assert "margin" in registry.get("limit_policies")


def test_a_real_ctrl_c_while_plugins_load_still_interrupts(fresh_registry, tmp_path):
    import signal

    before = signal.getsignal(signal.SIGINT)
    (tmp_path / "broken_plugin_sigint.py").write_text(
        "import signal\nsignal.raise_signal(signal.SIGINT)\n"
    )
    write_dist(tmp_path, "broken_plugin_sigint", "sigint-ep", "broken_plugin_sigint")
    fresh_registry.syspath_prepend(str(tmp_path))
    registry.reset()
    with pytest.raises(KeyboardInterrupt):
        retempo.robots()
    assert signal.getsignal(signal.SIGINT) is before


def test_builtin_name_is_refused_and_other_registrations_stand(fresh_registry):
    from retempo.limits import model_policy

    def impostor(robot, **options):
        raise AssertionError("never called")

    class Impostor:
        @retempo.hookimpl
        def register_limit_policies(self, register):
            register("model", impostor)
            register("strict", impostor)

    registry.register_plugin(Impostor(), name="impostor")
    with pytest.warns(
        PluginWarning,
        match=r"'impostor': limit policy 'model' refused, it is already registered by"
        r" built-in plugin 'retempo.builtin.limits'.*RETEMPO_OVERRIDE_PLUGINS",
    ):
        policies = registry.get("limit_policies")
    assert policies["model"] is model_policy
    assert policies["strict"] is impostor
    info = {p.name: p for p in registry.plugins()}
    assert info["impostor"].refused == [
        "limit policy 'model' (registered by 'retempo.builtin.limits')"
    ]
    assert info["impostor"].provides == {"limit_policies": ["strict"]}
    assert "model" in info["retempo.builtin.limits"].provides["limit_policies"]


def test_explicit_override_replaces_a_builtin(fresh_registry):
    def mine(robot, **options):
        return None

    class Mine:
        @retempo.hookimpl
        def register_limit_policies(self, register):
            register("model", mine)

    registry.register_plugin(Mine(), name="my-limits", override=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginWarning)
        assert registry.lookup("limit_policies", "model") is mine
    registry.unregister_plugin("my-limits")
    from retempo.limits import model_policy

    assert registry.lookup("limit_policies", "model") is model_policy


def test_override_env_names_an_entry_point_plugin(fresh_registry, tmp_path):
    (tmp_path / "tiny_robot_policy.py").write_text(
        "import retempo\n\n"
        "def mine(robot, **options):\n    return None\n\n"
        "@retempo.hookimpl\n"
        "def register_limit_policies(register):\n    register('margin', mine)\n"
    )
    write_dist(tmp_path, "tiny_robot_policy", "policy-ep", "tiny_robot_policy")
    fresh_registry.syspath_prepend(str(tmp_path))
    registry.reset()
    with pytest.warns(PluginWarning, match="'policy-ep': limit policy 'margin' refused"):
        assert registry.lookup("limit_policies", "margin").__module__ == "retempo.limits"
    fresh_registry.setenv("RETEMPO_OVERRIDE_PLUGINS", "other, policy-ep")
    registry.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginWarning)
        assert registry.lookup("limit_policies", "margin").__module__ == "tiny_robot_policy"


def test_bundled_robot_name_is_kept_over_a_third_party_one(fresh_registry, tmp_path):
    if not any(
        ep.name == "hrp2" and ep.dist is not None and ep.dist.name == "retempo-hrp2"
        for ep in importlib.metadata.entry_points(group="retempo")
    ):
        pytest.skip("the bundled retempo-hrp2 plugin is not installed")
    # Found first on sys.path, yet the bundled plugin keeps its name.
    (tmp_path / "tiny_robot_fake.py").write_text(TINY_MODULE.format(name="hrp2"))
    write_dist(tmp_path, "tiny_robot_fake", "fake-hrp2", "tiny_robot_fake")
    fresh_registry.syspath_prepend(str(tmp_path))
    registry.reset()
    with pytest.warns(
        PluginWarning, match="'fake-hrp2': robot 'hrp2' refused.*bundled plugin 'hrp2'"
    ):
        factory = registry.lookup("robots", "hrp2")
    assert factory.__module__.startswith("retempo_hrp2")
    infos = {p.name: p for p in registry.plugins()}
    assert infos["hrp2"].bundled and not infos["fake-hrp2"].bundled


def test_robot_files_load_through_registered_loaders(fresh_registry, tmp_path):
    """``load_robot(path)`` picks the loader registered for the file's suffix:
    MJCF is built in, ``.urdf`` comes from the retempo-urdf plugin, and a
    third-party plugin can add its own format."""
    loaders = registry.get("robot_loaders")
    assert {".xml", ".mjcf", ".urdf"} <= set(loaders)
    seen = []

    class Plugin:
        @retempo.hookimpl
        def register_robot_loaders(self, register):
            def load(path, **options):
                seen.append((path.name, options))
                return toy_robot("from_file")

            register(".toy", load)

    registry.register_plugin(Plugin(), name="toy-format")
    f = tmp_path / "bot.toy"
    f.write_text("toy\n")
    robot = load_robot(f, colour="red")
    assert robot.name == "from_file" and seen == [("bot.toy", {"colour": "red"})]
    with pytest.raises(RetempoError, match=r"unknown robot file type '\.nope'.*\.toy"):
        (tmp_path / "bot.nope").write_text("?")
        load_robot(tmp_path / "bot.nope")
