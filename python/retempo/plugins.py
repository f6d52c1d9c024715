"""Loading plugins and collecting what they register.

Built-in plugins (``DEFAULT_PLUGINS``) load exactly like third-party ones.
Third-party plugins come from the ``retempo`` entry-point group; set
``RETEMPO_LOAD_PLUGINS`` to a comma-separated list of entry-point names to load
only those (an empty value loads none).

Plugins are isolated from the host and from each other:

* A plugin that fails to import, or whose hook raises, is reported by name (a
  :class:`PluginWarning`, the log, and the ``error`` of its :class:`PluginInfo`)
  and skipped; the others still load. This includes ``SystemExit`` and a
  ``KeyboardInterrupt`` the plugin raises itself; only a real Ctrl-C (SIGINT
  while plugins load) still interrupts the host.
* Hook implementations for hooks retempo does not define (say, from a plugin
  written for a newer retempo) are reported once, when the plugin is
  registered, and ignored; the plugin's known hooks still work. Mark them
  ``@hookimpl(optionalhook=True)`` to ignore them silently.
* Names are first come, first served in this order of precedence: built-in
  plugins (``DEFAULT_PLUGINS``), then the plugins bundled with retempo
  (``BUNDLED_PLUGINS``), then all others in the order they were registered.
  A later plugin that registers a name already taken is refused that name (a
  :class:`PluginWarning` names both plugins); its other registrations stand.
* To let a plugin replace names of built-in or bundled plugins, name it
  explicitly: list its entry-point name in ``RETEMPO_OVERRIDE_PLUGINS``
  (comma-separated), or pass ``override=True`` to :func:`register_plugin`.
  Such plugins come first in the order above.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import logging
import os
import signal
import threading
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import pluggy

from . import hookspecs
from .errors import RetempoError

__all__ = [
    "BUNDLED_PLUGINS",
    "DEFAULT_PLUGINS",
    "OVERRIDE_ENV",
    "PluginInfo",
    "PluginWarning",
    "get",
    "lookup",
    "plugin_manager",
    "plugins",
    "register_plugin",
    "reset",
    "unregister_plugin",
]

log = logging.getLogger("retempo.plugins")

DEFAULT_PLUGINS: list[str] = [
    "retempo.builtin.beats",
    "retempo.builtin.keyposes",
    "retempo.builtin.limits",
    "retempo.builtin.robots",
]
"""Modules of retempo itself that register as plugins, the same way third-party ones do."""

BUNDLED_PLUGINS: dict[str, str] = {
    "hrp2": "retempo-hrp2",
    "jvrc1": "retempo-jvrc1",
    "urdf": "retempo-urdf",
}
"""Entry-point names of the plugins shipped with retempo (``plugins/``), and the
distribution each must come from to count as bundled."""

ENTRY_POINT_GROUP = "retempo"
LOAD_ENV = "RETEMPO_LOAD_PLUGINS"
OVERRIDE_ENV = "RETEMPO_OVERRIDE_PLUGINS"
"""Comma-separated plugin names allowed to replace names of built-in and bundled plugins."""

_LABELS = {
    "robots": "robot",
    "robot_loaders": "robot loader",
    "limit_policies": "limit policy",
    "keypose_detectors": "keypose detector",
    "beat_sources": "beat source",
}

# Precedence of a plugin's registrations; lower comes first.
_OVERRIDE, _BUILTIN, _BUNDLED, _OTHER = 0, 1, 2, 3


@dataclass
class PluginInfo:
    """What ``retempo plugins`` shows about one plugin.

    ``refused`` lists the names this plugin registered but did not get,
    because a plugin of higher precedence (or an earlier one) has them."""

    name: str
    builtin: bool
    provides: dict[str, list[str]] = field(default_factory=dict)
    error: str | None = None
    bundled: bool = False
    refused: list[str] = field(default_factory=list)


class PluginWarning(UserWarning):
    """A plugin failed to load or to register; it (or that registration) was skipped."""


_lock = threading.RLock()
_pm: pluggy.PluginManager | None = None
_loading = False
_errors: dict[str, list[str]] = {}
_builtin: set[str] = set()
_bundled: set[str] = set()
_overrides: set[str] = set()  # register_plugin(..., override=True)
_env_overrides: set[str] = set()  # RETEMPO_OVERRIDE_PLUGINS, read when plugins load
_cache: dict[str, dict[str, tuple[str, Any]]] = {}
_refused: dict[str, dict[str, list[str]]] = {}  # kind -> plugin -> refused entries


def _warn(msg: str) -> None:
    log.warning(msg)
    warnings.warn(msg, PluginWarning, stacklevel=4)


def _note(name: str, msg: str) -> None:
    """Report a problem of plugin ``name``; it becomes the plugin's ``error``."""
    errors = _errors.setdefault(name, [])
    if msg not in errors:
        errors.append(msg)
    _warn(msg)


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _env_names(var: str) -> set[str] | None:
    value = os.environ.get(var)
    if value is None:
        return None
    return {n.strip() for n in value.split(",") if n.strip()}


class _InterruptWatch:
    """Tells a real Ctrl-C from a ``KeyboardInterrupt`` raised by plugin code.

    While active in the main thread, SIGINT goes through a wrapper that records
    it before calling the previous handler."""

    def __init__(self) -> None:
        self.fired = False
        self._previous: Any = None
        self._installed = False

    def __enter__(self) -> _InterruptWatch:
        if threading.current_thread() is not threading.main_thread():
            return self  # SIGINT is only delivered to the main thread
        try:
            previous = signal.getsignal(signal.SIGINT)
            if callable(previous):

                def handler(signum: int, frame: Any) -> Any:
                    self.fired = True
                    return previous(signum, frame)

                self._previous = previous
                self._installed = True
                signal.signal(signal.SIGINT, handler)
        except (ValueError, OSError, AttributeError):
            self._installed = False
        return self

    def __exit__(
        self, tp: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, self._previous)
            self._installed = False

    def must_propagate(self, exc: BaseException) -> bool:
        """Whether ``exc``, escaping from plugin code, belongs to the host."""
        return isinstance(exc, KeyboardInterrupt) and self.fired


class _Manager(pluggy.PluginManager):
    """Skips (and records) hook implementations of hooks retempo has no spec for."""

    def __init__(self) -> None:
        super().__init__("retempo")
        self.dropped: list[str] = []

    def parse_hookimpl_opts(self, plugin: Any, name: str) -> Any:
        opts = super().parse_hookimpl_opts(plugin, name)
        if opts is None:
            return None
        hook_name = opts.get("specname") or name
        hook = getattr(self.hook, hook_name, None)
        if (hook is None or not hook.has_spec()) and not opts.get("optionalhook"):
            self.dropped.append(hook_name)
            return None
        return opts


def _register(pm: _Manager, plugin: Any, name: str | None) -> str | None:
    """``pm.register`` that reports and drops unknown hooks; pluggy's errors propagate."""
    pm.dropped = []
    registered = pm.register(plugin, name=name)
    dropped, pm.dropped = pm.dropped, []
    if registered is not None and dropped:
        known = ", ".join(f"register_{k}" for k in hookspecs.KINDS)
        _note(
            registered,
            f"retempo plugin {registered!r} implements unknown hook(s)"
            f" {', '.join(sorted(set(dropped)))}; they are ignored (retempo's hooks: {known})",
        )
    return registered


def _load(pm: _Manager, name: str, loader: Callable[[], Any], watch: _InterruptWatch) -> bool:
    """Import and register one plugin; report and skip it if that fails."""
    plugin = None
    try:
        plugin = loader()
        if plugin is None:
            raise RetempoError("its entry point refers to None")
        _register(pm, plugin, name)
    except BaseException as exc:
        if watch.must_propagate(exc):
            raise
        if plugin is not None and pm.get_plugin(name) is plugin:
            pm.unregister(name=name)
        _note(name, f"retempo plugin {name!r} failed to load: {_describe(exc)}")
        return False
    return True


def _is_bundled(ep: importlib.metadata.EntryPoint) -> bool:
    dist = getattr(ep, "dist", None)
    dist_name = getattr(dist, "name", None) if dist is not None else None
    wanted = BUNDLED_PLUGINS.get(ep.name)
    return wanted is not None and dist_name is not None and _norm(dist_name) == _norm(wanted)


def _norm(dist: str) -> str:
    return dist.lower().replace("_", "-").replace(".", "-")


def plugin_manager() -> pluggy.PluginManager:
    """The process-wide plugin manager, loading plugins on first use."""
    global _pm, _loading
    with _lock:
        if _pm is not None:
            return _pm
        if _loading:
            raise RetempoError(
                "plugins are still loading: a plugin cannot look up registrations when imported"
            )
        _loading = True
        try:
            pm = _Manager()
            pm.add_hookspecs(hookspecs)
            _env_overrides.clear()
            _env_overrides.update(_env_names(OVERRIDE_ENV) or ())
            with _InterruptWatch() as watch:
                for modname in DEFAULT_PLUGINS:
                    if _load(pm, modname, lambda m=modname: importlib.import_module(m), watch):
                        _builtin.add(modname)
                allow = _env_names(LOAD_ENV)
                eps = [
                    ep
                    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
                    if allow is None or ep.name in allow
                ]
                eps.sort(key=lambda ep: not _is_bundled(ep))  # stable: bundled ones first
                for ep in eps:
                    if pm.has_plugin(ep.name):
                        dist = getattr(getattr(ep, "dist", None), "name", None) or "?"
                        _note(
                            f"{ep.name} ({dist})",
                            f"retempo plugin {ep.name!r} of distribution {dist!r} refused:"
                            f" a plugin named {ep.name!r} is already loaded",
                        )
                        continue
                    if _load(pm, ep.name, ep.load, watch) and _is_bundled(ep):
                        _bundled.add(ep.name)
            # _Manager drops unknown hooks, so this only guards against pluggy changes.
            try:
                pm.check_pending()
            except pluggy.PluginValidationError as exc:
                bad = pm.get_name(exc.plugin) or "?"
                pm.unregister(exc.plugin)
                _note(bad, f"retempo plugin {bad!r} failed to load: {_describe(exc)}")
            _pm = pm
            return pm
        finally:
            _loading = False


def reset() -> None:
    """Forget loaded plugins and registrations (the next lookup reloads them)."""
    global _pm
    with _lock:
        _pm = None
        _errors.clear()
        _builtin.clear()
        _bundled.clear()
        _overrides.clear()
        _env_overrides.clear()
        _cache.clear()
        _refused.clear()


def register_plugin(plugin: Any, name: str | None = None, *, override: bool = False) -> str:
    """Register a plugin object at run time (tests, notebooks). Returns its name.

    With ``override=True`` its registrations take precedence over those of
    built-in and bundled plugins (see the module documentation)."""
    with _lock:
        pm = plugin_manager()
        assert isinstance(pm, _Manager)
        try:
            registered = _register(pm, plugin, name)
        except ValueError as exc:
            raise RetempoError(f"plugin {name!r} is already registered ({exc})") from None
        except pluggy.PluginValidationError as exc:
            raise RetempoError(f"plugin {name!r}: {exc}") from None
        if registered is None:
            raise RetempoError(f"plugin {name!r} is blocked")
        if override:
            _overrides.add(registered)
        _cache.clear()
        _refused.clear()
        return registered


def unregister_plugin(name: str) -> None:
    with _lock:
        plugin_manager().unregister(name=name)
        _overrides.discard(name)
        _cache.clear()
        _refused.clear()


def _rank(name: str) -> int:
    if name in _overrides or name in _env_overrides:
        return _OVERRIDE
    if name in _builtin:
        return _BUILTIN
    if name in _bundled:
        return _BUNDLED
    return _OTHER


def _who(name: str) -> str:
    rank = _rank(name)
    if rank == _BUILTIN:
        return f"built-in plugin {name!r}"
    if rank == _BUNDLED:
        return f"bundled plugin {name!r}"
    return f"plugin {name!r}"


def _collect(kind: str) -> dict[str, tuple[str, Any]]:
    if kind not in hookspecs.KINDS:
        raise RetempoError(f"kind: unknown plugin kind {kind!r}; one of {sorted(hookspecs.KINDS)}")
    with _lock:
        if kind in _cache:
            return _cache[kind]
        pm = plugin_manager()
        label = _LABELS[kind]
        found: dict[str, tuple[str, Any]] = {}
        refused: dict[str, list[str]] = {}
        hook = getattr(pm.hook, f"register_{kind}")
        order = {name: i for i, (name, _) in enumerate(pm.list_name_plugin())}
        impls = sorted(
            hook.get_hookimpls(),
            key=lambda impl: (_rank(impl.plugin_name), order.get(impl.plugin_name, len(order))),
        )
        # Call each implementation on its own so one broken plugin cannot hide the rest.
        with _InterruptWatch() as watch:
            for impl in impls:
                owner = impl.plugin_name

                def register(name: Any, obj: Any, *_: Any, _owner: str = owner, **__: Any) -> None:
                    if not isinstance(name, str) or not name:
                        _note(
                            _owner,
                            f"retempo plugin {_owner!r} registered a {label} without a name"
                            f" ({name!r}); it is ignored",
                        )
                        return
                    held = found.get(name)
                    if held is None or held[0] == _owner:
                        found[name] = (_owner, obj)
                        return
                    holder = held[0]
                    mine, theirs = _rank(_owner), _rank(holder)
                    refused.setdefault(_owner, []).append(
                        f"{label} {name!r} (registered by {holder!r})"
                    )
                    if theirs == _OVERRIDE and mine in (_BUILTIN, _BUNDLED):
                        log.info(
                            "%s %r: plugin %r replaces the one of %s (explicit override)",
                            label,
                            name,
                            holder,
                            _who(_owner),
                        )
                    elif theirs in (_BUILTIN, _BUNDLED) and mine == _OTHER:
                        _warn(
                            f"retempo plugin {_owner!r}: {label} {name!r} refused, it is already"
                            f" registered by {_who(holder)}; to replace it, name {_owner!r} in"
                            f" {OVERRIDE_ENV} (or register_plugin(..., override=True))"
                        )
                    else:
                        _warn(
                            f"{label} {name!r} is registered by both {holder!r} and {_owner!r};"
                            f" {holder!r} keeps it"
                        )

                try:
                    impl.function(register)
                except BaseException as exc:
                    if watch.must_propagate(exc):
                        raise
                    _note(
                        owner,
                        f"retempo plugin {owner!r} failed in register_{kind}: {_describe(exc)}",
                    )
        _cache[kind] = found
        _refused[kind] = refused
        return found


def get(kind: str) -> dict[str, Any]:
    """Everything registered of ``kind`` (``"robots"``, ``"limit_policies"``,
    ``"keypose_detectors"``, ``"beat_sources"``), by name."""
    return {name: obj for name, (_, obj) in sorted(_collect(kind).items())}


def lookup(kind: str, name: str) -> Any:
    """One registered thing, or a :class:`RetempoError` listing what exists."""
    found = _collect(kind)
    if name not in found:
        known = ", ".join(sorted(found)) or "none"
        label = kind.replace("_", " ")
        label = label[:-3] + "y" if label.endswith("ies") else label.removesuffix("s")
        raise RetempoError(f"no {label} named {name!r} is installed (installed: {known})")
    return found[name][1]


def plugins() -> list[PluginInfo]:
    """Every plugin that was loaded or failed to load, with what it provides."""
    with _lock:
        pm = plugin_manager()
        for kind in hookspecs.KINDS:
            _collect(kind)

        def info(name: str) -> PluginInfo:
            if name not in infos:
                infos[name] = PluginInfo(
                    name=name, builtin=name in _builtin, bundled=name in _bundled
                )
            return infos[name]

        infos: dict[str, PluginInfo] = {}
        for name, _plugin in pm.list_name_plugin():
            info(name)
        for kind in hookspecs.KINDS:
            for thing, (owner, _) in _cache[kind].items():
                info(owner).provides.setdefault(kind, []).append(thing)
            for owner, entries in _refused.get(kind, {}).items():
                info(owner).refused.extend(entries)
        for name, errs in _errors.items():
            info(name).error = "; ".join(errs)
        return sorted(infos.values(), key=lambda p: (not p.builtin, p.name))
