"""Plugin discovery: predictors, controllers and channels found through entry points.

A plugin is a class that some installed distribution declares under the entry-point group
``swarmcast.<kind>`` (``swarmcast.predictors``, ``swarmcast.controllers``, ``swarmcast.channels``),
with the entry-point name equal to the class name::

    [project.entry-points."swarmcast.predictors"]
    MyPredictor = "my_package.predictors:MyPredictor"

Discovery reads metadata only, lazily, on first use (never at import), so ``swarmcast`` imports fast
and a broken third-party package cannot break it. A plugin that fails to load (import error, name
mismatch, wrong base class, a method or key its contract needs, see
:func:`swarmcast.core.contracts.contract_problems`, the same name declared twice) is recorded with status
``'error'``, warned about once with :class:`PluginLoadWarning`, and fails only when asked for: then
:meth:`Registry.get` raises :class:`PluginError` naming the entry point, the distribution and the
original error.

Example:
    >>> from swarmcast.core.registry import registry
    >>> reg = registry("predictors")
    >>> len(reg.names()) > 0  # every installed distribution's predictors
    True
    >>> reg.get("NoSuchPredictor")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    swarmcast.core.registry.PluginError: no predictors plugin named 'NoSuchPredictor' ...
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import importlib
import importlib.metadata as metadata
import inspect
import re
import sys
import threading
import warnings
from collections.abc import Iterable
from typing import Any, Literal, get_args

from swarmcast.core.config import ConfigError

Kind = Literal["predictors", "controllers", "channels"]
Status = Literal["ok", "error", "not loaded"]

KINDS: tuple[Kind, ...] = get_args(Kind)
GROUP_PREFIX = "swarmcast"


class PluginError(LookupError, ConfigError):
    """A plugin was asked for and cannot be provided (unknown, broken or ambiguous name), or a
    component spec cannot be built (unknown argument, rejected value).

    A :class:`LookupError` so ``except LookupError`` callers keep working, and a
    :class:`~swarmcast.core.config.ConfigError` (a ``ValueError``) like every other recipe problem;
    not a :class:`KeyError`, whose ``str`` would wrap this multi-part message in quotes.
    """


class PluginLoadWarning(UserWarning):
    """A discovered plugin could not be loaded; the registry keeps going without it."""


@dataclasses.dataclass
class PluginRecord:
    """What is known about one declared plugin (one entry point of one distribution)."""

    name: str
    kind: Kind
    value: str  # "module:attr", as declared
    distribution: str | None  # None when the entry point carries no distribution
    version: str | None
    status: Status = "not loaded"
    error: str | None = None
    cls: type | None = None
    # Kept for ``raise ... from`` and to load exactly what was declared; not part of equality.
    entry_point: metadata.EntryPoint | None = dataclasses.field(default=None, repr=False, compare=False)
    exception: BaseException | None = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def declaration(self) -> str:
        """The entry point as written in metadata, ``"Name = module:attr"``."""
        return f"{self.name} = {self.value}"

    @property
    def provider(self) -> str:
        """``"dist version"`` for messages, or ``"unknown distribution"``."""
        if self.distribution is None:
            return "unknown distribution"
        return f"{self.distribution} {self.version}" if self.version else self.distribution


def group_name(kind: Kind) -> str:
    """The entry-point group a kind is discovered from, e.g. ``'swarmcast.predictors'``."""
    return f"{GROUP_PREFIX}.{kind}"


def _check_kind(kind: str) -> Kind:
    # Literal types are not enforced at run time; a typo here would silently find nothing.
    if kind not in KINDS:
        raise ValueError(f"unknown plugin kind {kind!r}; expected one of {', '.join(KINDS)}")
    return kind  # type: ignore[return-value]


def _normalize_dist(name: str) -> str:
    # PEP 503 normalisation: "My_Dist" and "my-dist" are one distribution.
    return re.sub(r"[-_.]+", "-", name).lower()


def _describe_exception(exc: BaseException) -> str:
    # One line, so tables and messages stay readable; the full traceback stays on ``exception``.
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def _qualified(obj: object) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


class Registry:
    """The plugins of one kind, discovered lazily from an entry-point group.

    Args:
        kind: which plugins: ``'predictors'``, ``'controllers'`` or ``'channels'``.
        base: if given, a loaded class that is not a subclass of it is a load error.
        group: entry-point group to read instead of ``swarmcast.<kind>`` (tests scope discovery
            with it so the installed plugins do not interfere).
    """

    def __init__(self, kind: Kind, base: type | None = None, group: str | None = None) -> None:
        self.kind: Kind = _check_kind(kind)
        self.base = base
        self.group = group if group is not None else group_name(kind)
        self._records: list[PluginRecord] | None = None  # None until discovered
        self._warned: set[int] = set()  # ids of records already warned about
        # Discovery and loading mutate shared records; a lock keeps concurrent first uses sane.
        self._lock = threading.RLock()

    def __repr__(self) -> str:
        state = "undiscovered" if self._records is None else f"{len(self._records)} records"
        return f"Registry(kind={self.kind!r}, group={self.group!r}, {state})"

    # --- discovery ----------------------------------------------------------------------------

    def _discover(self) -> list[PluginRecord]:
        with self._lock:
            if self._records is None:
                self._records = _mark_duplicates(_read_entry_points(self.group, self.kind), self.group)
            return self._records

    def names(self) -> list[str]:
        """Sorted, unique names of every declared plugin (broken ones included); loads nothing."""
        return sorted({r.name for r in self._discover()})

    def records(self) -> list[PluginRecord]:
        """Every declared plugin, sorted by name then distribution; loads nothing."""
        return list(self._discover())

    def __contains__(self, name: object) -> bool:
        return any(r.name == name for r in self._discover())

    # --- loading ------------------------------------------------------------------------------

    def load_all(self, warn: bool = True) -> list[PluginRecord]:
        """Try to load every plugin; returns the records with status ``'ok'`` or ``'error'``.

        ``warn=False`` is for callers that show the errors themselves (the plugin table).
        """
        with self._lock:
            for record in self._discover():
                self._load(record)
                if warn:
                    self._warn_once(record)
            return self.records()

    def get(self, name: str) -> type:
        """The plugin class called ``name``; raises :class:`PluginError` if unknown or broken."""
        with self._lock:
            matches = [r for r in self._discover() if r.name == name]
            if not matches:
                raise PluginError(self._unknown_message(name))
            record = matches[0]  # duplicates all carry the same error, naming every provider
            self._load(record)
            self._warn_once(record)
            if record.status != "ok" or record.cls is None:
                raise PluginError(self._broken_message(record)) from record.exception
            return record.cls

    def _load(self, record: PluginRecord) -> None:
        # Each record is loaded at most once; a failure is cached so it is not re-imported and
        # re-warned on every request.
        if record.status != "not loaded":
            return
        try:
            obj = _load_entry_point(record)
        except Exception as exc:  # any import-time failure of third-party code must be contained
            _fail(record, _describe_exception(exc), exc)
            return
        problem = self._check_loaded(record, obj)
        if problem is not None:
            _fail(record, problem)
            return
        record.cls = obj
        record.status = "ok"

    def _check_loaded(self, record: PluginRecord, obj: object) -> str | None:
        if not isinstance(obj, type):
            return f"{record.value} is a {type(obj).__name__}, not a class"
        if obj.__name__ != record.name:
            # Configs refer to plugins by class name; a differing entry-point name would make the
            # same plugin answer to two names depending on the path taken.
            return (
                f"entry-point name {record.name!r} does not match the class name {obj.__name__!r} "
                f"of {record.value}; the entry point must be named {obj.__name__!r}"
            )
        if self.base is not None and not issubclass(obj, self.base):
            return f"{_qualified(obj)} is not a subclass of the expected base {_qualified(self.base)}"
        # A class deriving from a contract imported its module; one that does not is not judged (no torch import).
        contracts = sys.modules.get("swarmcast.core.contracts")
        problems = contracts.contract_problems(obj) if contracts is not None else []
        return "; ".join(problems) or None

    def _warn_once(self, record: PluginRecord) -> None:
        if record.status != "error" or id(record) in self._warned:
            return
        self._warned.add(id(record))
        warnings.warn(
            f"{self.group} plugin {record.declaration!r} from {record.provider} cannot be used: "
            f"{record.error}",
            PluginLoadWarning,
            stacklevel=3,  # past _warn_once and get/load_all, to the caller's line
        )

    # --- messages -----------------------------------------------------------------------------

    def _unknown_message(self, name: str) -> str:
        known = self.names()
        message = f"no {self.kind} plugin named {name!r} in entry-point group {self.group!r}"
        suggestion = _suggest(name, known)
        if suggestion is not None:
            message += f"; did you mean {suggestion!r}?"
        return f"{message} Known {self.kind}: {', '.join(known) if known else '(none installed)'}"

    def _broken_message(self, record: PluginRecord) -> str:
        return (
            f"{self.kind} plugin {record.name!r} (entry point {record.declaration!r} in group "
            f"{self.group!r}, distribution {record.provider}) cannot be loaded: {record.error}"
        )


def _read_entry_points(group: str, kind: Kind) -> list[PluginRecord]:
    """One record per distinct (name, value, distribution) declared in ``group``."""
    seen: set[tuple[str, str, str | None]] = set()
    records: list[PluginRecord] = []
    for ep in metadata.entry_points(group=group):
        dist = getattr(ep, "dist", None)
        dist_name: str | None = dist.name if dist is not None else None
        # The same distribution can be visible twice (editable finder + a stale dist-info on
        # sys.path); that is one plugin, not a clash.
        key = (ep.name, ep.value, _normalize_dist(dist_name) if dist_name else None)
        if key in seen:
            continue
        seen.add(key)
        records.append(
            PluginRecord(
                name=ep.name,
                kind=kind,
                value=ep.value,
                distribution=dist_name,
                version=dist.version if dist is not None else None,
                entry_point=ep,
            )
        )
    records.sort(key=lambda r: (r.name, r.distribution or "", r.value))
    return records


def _mark_duplicates(records: list[PluginRecord], group: str) -> list[PluginRecord]:
    """Mark every record whose name is declared more than once as an error naming all providers."""
    by_name: dict[str, list[PluginRecord]] = {}
    for record in records:
        by_name.setdefault(record.name, []).append(record)
    for name, clash in by_name.items():
        if len(clash) < 2:
            continue
        providers = " and ".join(f"{r.provider} ({r.value})" for r in clash)
        message = (
            f"plugin name {name!r} is declared more than once in group {group!r}: by {providers}; "
            f"uninstall one of them or rename its entry point and class"
        )
        for record in clash:
            _fail(record, message)
    return records


def _fail(record: PluginRecord, message: str, exc: BaseException | None = None) -> None:
    record.status = "error"
    record.error = message
    record.exception = exc
    record.cls = None


def _load_entry_point(record: PluginRecord) -> object:
    if record.entry_point is not None:
        return record.entry_point.load()
    return _import_dotted(record.value.replace(":", "."))


def _suggest(name: str, known: list[str]) -> str | None:
    # Case slips ("oracle") are the most common typo; difflib catches the rest.
    by_lower = {k.lower(): k for k in known}
    if name.lower() in by_lower:
        return by_lower[name.lower()]
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    return close[0] if close else None


def _import_dotted(path: str) -> object:
    """Import ``pkg.module.Attr[.Nested]``: the longest importable module prefix, then attributes."""
    parts = path.split(".")
    for split in range(len(parts) - 1, 0, -1):
        module_name = ".".join(parts[:split])
        try:
            obj: object = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            # Only "this prefix is not a module" means try a shorter one; a missing dependency
            # inside an existing module is a real error and must surface.
            if exc.name is not None and (module_name == exc.name or module_name.startswith(exc.name + ".")):
                continue
            raise
        for attr in parts[split:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(f"no importable module in {path!r}", name=parts[0])


@functools.cache
def registry(kind: Kind) -> Registry:
    """The shared registry of ``kind`` (one per kind per process; see :func:`clear_cache`)."""
    return Registry(kind)


def clear_cache() -> None:
    """Forget discovered plugins, so newly installed distributions (or test fixtures) are seen."""
    registry.cache_clear()
    role_class.cache_clear()
    importlib.invalidate_caches()  # also drops importlib.metadata's per-path directory caches


def resolve_class_path(kind: Kind, class_path: str, base: type | None = None) -> type:
    """A plugin class from a short entry-point name (``'MyPredictor'``) or a dotted path.

    Dotted paths (``'pkg.module.Class'`` or ``'pkg.module:Class'``) are imported directly, so
    unregistered classes (a notebook's, a test's) work too. Raises :class:`PluginError`.
    """
    _check_kind(kind)
    if "." not in class_path and ":" not in class_path:
        cls = registry(kind).get(class_path)
    else:
        cls = _resolve_dotted(kind, class_path)
    if base is not None and not issubclass(cls, base):
        raise PluginError(
            f"{class_path!r} resolved to {_qualified(cls)}, not a subclass of {_qualified(base)}"
        )
    return cls


def _resolve_dotted(kind: Kind, class_path: str) -> type:
    try:
        obj = _import_dotted(class_path.replace(":", "."))
    except Exception as exc:
        raise PluginError(f"cannot import {kind} class {class_path!r}: {_describe_exception(exc)}") from exc
    if not isinstance(obj, type):
        raise PluginError(f"{class_path!r} is a {type(obj).__name__}, not a class")
    return obj


def plugin_versions(kinds: Iterable[Kind] | None = None) -> dict[str, str]:
    """``{plugin name: 'dist==version'}`` for manifests and run tags; reads metadata, imports nothing.

    A name declared by several distributions maps to all of them, comma separated, so the
    ambiguity is visible in the manifest rather than hidden.
    """
    providers: dict[str, list[str]] = {}
    for kind in kinds if kinds is not None else KINDS:
        for record in registry(kind).records():
            pin = f"{record.distribution or 'unknown'}=={record.version or 'unknown'}"
            pins = providers.setdefault(record.name, [])
            if pin not in pins:
                pins.append(pin)
    return {name: ", ".join(pins) for name, pins in sorted(providers.items())}


# --- building components from specs ------------------------------------------------------------

ROLE_GROUP = f"{GROUP_PREFIX}.roles"


def _kind_base(kind: Kind) -> type:
    # Lazy: `swarmcast plugins list` reads the registry without importing torch (the contracts do).
    from swarmcast.core import contracts

    return {"predictors": contracts.Predictor, "controllers": contracts.Controller,
            "channels": contracts.Channel}[kind]


@functools.cache
def role_class(role: str) -> type:
    """The plugin class that fills a framework role (``controller``, ``sensing``, ``channel``,
    ``oracle``; :data:`swarmcast.core.contracts.ROLES`), declared under the entry-point group
    ``swarmcast.roles`` by whichever distribution provides it. The class must also be a registered
    plugin of its kind, under its own name. Raises :class:`PluginError`."""
    from swarmcast.core.contracts import ROLES  # lazy, as in _kind_base

    if role not in ROLES:
        raise PluginError(f"unknown role {role!r}; roles are {', '.join(ROLES)}")
    kind: Kind = ROLES[role]  # type: ignore[assignment]
    declared = [ep for ep in metadata.entry_points(group=ROLE_GROUP) if ep.name == role]
    values = sorted({ep.value for ep in declared})
    if not values:
        raise PluginError(f"no distribution declares the {role!r} role (entry-point group {ROLE_GROUP!r}); install "
                          f"swarmcast's first-party plugins or name a {kind[:-1]} class_path explicitly")
    if len(values) > 1:
        raise PluginError(f"the {role!r} role is declared more than once in {ROLE_GROUP!r} ({', '.join(values)}); "
                          "uninstall one of the distributions or name the class_path explicitly")
    name = values[0].rsplit(":", 1)[-1].rsplit(".", 1)[-1]
    cls = registry(kind).get(name)
    if f"{cls.__module__}:{cls.__qualname__}" != values[0]:
        raise PluginError(f"the {role!r} role points to {values[0]} but the {kind} plugin {name!r} is "
                          f"{_qualified(cls)}; the role must name a registered plugin")
    return cls


@dataclasses.dataclass
class ComponentSpec:
    """A component by its short ``class_path`` (entry-point name) or dotted path, with ``init_args``
    (the one spec type of the framework; recipes write it as ``{class_path: Name, init_args: {...}}``);
    ``class_path: null`` takes the plugin that fills the framework's role for that slot.

    >>> ComponentSpec("Ideal", {"n_neighbours": 4}).init_args
    {'n_neighbours': 4}
    """

    class_path: str | None = None
    init_args: dict[str, Any] = dataclasses.field(default_factory=dict)


def spec_parts(spec: Any, where: str) -> tuple[Any, dict[str, Any]]:
    """``(class_path, init_args)`` of a spec in any accepted form (a mapping with exactly those keys, a
    :class:`ComponentSpec` or another object with those fields, a bare class-path string); the one shape
    check of specs. Raises :class:`PluginError` naming ``where``.

    >>> spec_parts({"class_path": "Ideal"}, "channel")
    ('Ideal', {})
    >>> spec_parts({"class": "Ideal"}, "model.channels[0]")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    swarmcast.core.registry.PluginError: model.channels[0]: a component spec has keys class_path and init_args, ...
    """
    if isinstance(spec, str):
        return spec, {}
    if isinstance(spec, dict):
        unknown = sorted(set(spec) - {"class_path", "init_args"})
        if unknown:
            raise PluginError(f"{where}: a component spec has keys class_path and init_args, got {unknown}; "
                              "write {class_path: Name, init_args: {...}}")
        args = spec.get("init_args") or {}
        if not isinstance(args, dict):
            raise PluginError(f"{where}.init_args must be a mapping of constructor arguments, got {args!r}")
        return spec.get("class_path"), dict(args)
    if hasattr(spec, "class_path"):
        return spec.class_path, dict(getattr(spec, "init_args", None) or {})
    raise PluginError(f"{where}: expected a {{class_path, init_args}} spec, got {type(spec).__name__} {spec!r}")


def _spec_class(class_path: Any, kind: Kind | None, role: str | None, where: str) -> type:
    """The class a spec's ``class_path`` names (a class, a plugin name, a dotted path, or None: the role's)."""
    base = _kind_base(kind) if kind is not None else None
    noun = kind[:-1] if kind is not None else "component"
    if isinstance(class_path, type):
        if base is not None and not issubclass(class_path, base):
            raise PluginError(f"{where}: {_qualified(class_path)} is not a {_qualified(base)}")
        return class_path
    if class_path is None:
        if role is None:
            known = f" plugin (known: {', '.join(registry(kind).names())})" if kind is not None else " class"
            raise PluginError(f"{where}: no class_path given; name a {noun}{known}")
        return role_class(role)
    try:
        if kind is None:
            if "." not in str(class_path) and ":" not in str(class_path):
                raise PluginError(f"{class_path!r} is not a dotted class path (package.module.Class)")
            return _resolve_dotted("component", str(class_path))
        return resolve_class_path(kind, str(class_path), base=base)
    except PluginError as err:
        raise PluginError(f"{where}.class_path: {err}") from err


def check_spec(spec: Any, kind: Kind | None, *, role: str | None = None, where: str | None = None) -> type:
    """The class a spec builds, with its shape and argument names checked, without building it
    (:class:`PluginError` naming ``where``, the field and a close name, as :func:`instantiate` would).

    >>> check_spec({"class_path": "lightning.pytorch.loggers.CSVLogger", "init_args": {"save_dir": "x"}}, None)
    <class 'lightning.pytorch.loggers.csv_logs.CSVLogger'>
    """
    if kind is not None:
        _check_kind(kind)
    where = where or (kind[:-1] if kind is not None else "component")
    if isinstance(spec, type):
        spec = {"class_path": spec}
    class_path, args = spec_parts(spec, where) if spec is not None else (None, {})
    cls = _spec_class(class_path, kind, role, where)
    check_init_args(cls, args, where, kind[:-1] if kind is not None else "component")
    return cls


def constructor_arguments(cls: type) -> tuple[list[str], bool]:
    """``(names, takes **kwargs)`` of ``cls(...)``'s keyword arguments (following ``**kwargs`` to bases)."""
    names: list[str] = []
    var_kw = False
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters
        for pname, param in list(params.items())[1:]:
            if param.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY):
                if pname not in names:
                    names.append(pname)
        if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            return names, False
        var_kw = True
    return names, var_kw


def check_init_args(cls: type, args: dict[str, Any], where: str, kind: str = "component") -> None:
    """:class:`PluginError` naming the argument, a close name and the known ones if ``cls`` lacks it."""
    known, open_kwargs = constructor_arguments(cls)
    if open_kwargs and not known:
        return
    for name in args:
        if name not in known:
            hint = _suggest(name, known)
            raise PluginError(f"{where}.init_args.{name}: {kind} {cls.__name__} has no argument {name!r}"
                              + (f"; did you mean {hint!r}?" if hint else "")
                              + f" (known: {', '.join(known) or 'none'})")


def instantiate(spec: Any, kind: Kind | None, *, role: str | None = None, where: str | None = None,
                defaults: dict[str, Any] | None = None, context: dict[str, Any] | None = None) -> Any:
    """Build a component from ``{"class_path", "init_args"}`` (a dict, a :class:`ComponentSpec` or another
    object with those fields, a bare class-path string, a class, or an already built instance of the
    kind's contract, returned as is): the one place where a spec becomes an object.

    ``kind`` is a plugin kind (short entry-point names or dotted paths, checked against the kind's
    contract) or None for a framework or library class by dotted path (a Lightning logger).
    ``class_path`` None (or no spec) takes the class of ``role``. ``defaults`` fill init_args the spec
    leaves out and ``context`` (the framework's construction contract, e.g.
    :func:`swarmcast.core.contracts.controller_context`) is passed too, both only for the arguments the
    constructor accepts.
    Every problem — unknown plugin (with a suggestion), unknown argument, a constructor that
    rejects its arguments — is one :class:`PluginError` naming ``where``.

    >>> logger = instantiate({"class_path": "lightning.pytorch.loggers.CSVLogger",
    ...                       "init_args": {"save_dir": "runs"}}, None, where="trainer.logger")
    >>> type(logger).__name__
    'CSVLogger'
    """
    if kind is not None:
        _check_kind(kind)
        if isinstance(spec, _kind_base(kind)):
            return spec
    where = where or (kind[:-1] if kind is not None else "component")
    if isinstance(spec, type):  # a class itself (a notebook's, a test's): its defaults
        spec = {"class_path": spec}
    class_path, args = spec_parts(spec, where) if spec is not None else (None, {})
    cls = _spec_class(class_path, kind, role, where)
    check_init_args(cls, args, where, kind[:-1] if kind is not None else "component")
    known, open_kwargs = constructor_arguments(cls)
    for name, value in (defaults or {}).items():
        if name not in args and (name in known or open_kwargs):
            args[name] = value
    extra = {k: v for k, v in (context or {}).items() if k in known or open_kwargs}
    try:
        return cls(**args, **extra)
    except (TypeError, ValueError) as err:
        raise PluginError(f"{where}: {cls.__name__}({', '.join(f'{k}={v!r}' for k, v in args.items())}) "
                          f"failed: {err}") from err
