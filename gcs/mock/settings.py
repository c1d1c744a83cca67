"""Settings described once, on the fields of a frozen dataclass: each field's command-line
option and allowed range, and one strict JSON form (the machinery of
:class:`gcs.mock.config.MockConfig`).

A field is a *setting* when its metadata holds a :class:`Setting`
(``field(default=200.0, metadata=option("--physics-hz", "Physics rate, Hz.", lo=10, hi=2000))``):
its option, its range (checked by :func:`check` whoever sets the field: the command
line, a Python caller, the JSON form) and its help text. A field holding a nested frozen
dataclass (the vehicle model, its limits) names settings of the nested fields instead
(``metadata=options(a_theta=Setting(...), ...)``); the nested class keeps its own
defaults. The command line builds its options from :func:`entries` (names, types,
defaults and help), so that a new setting is one new field.

The JSON form (:func:`to_json`, :func:`from_json`) holds every field, nested dataclasses
as objects and tuples as arrays, and is read back strictly: an unknown field, a value of
the wrong type (``true`` is no number, ``1.5`` no integer, ``null`` only where the field
allows None), a non-finite number or a value out of range is refused with a
:class:`SettingError` naming the field. Floats are written as ``repr`` writes them, so
every value comes back bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from ..errors import GcsError

T = TypeVar("T")

SETTING_KEY = "gcs.setting"
"""Field-metadata key of a field's :class:`Setting`."""
GROUP_KEY = "gcs.settings"
"""Field-metadata key of a nested dataclass field's :class:`Group`."""


class SettingError(GcsError, ValueError):
    """A value a setting does not allow, or a serialized form that cannot be read.

    ``fields`` are the dotted paths of the fields at fault (``"limits.max_tilt"``); the
    message names them through ``template`` (``{0}``, ``{1}``, ... stand for them), so
    that a command line can :meth:`render` it with its own option names.
    """

    def __init__(self, template: str, *fields: str) -> None:
        self.template = template
        self.fields = fields
        super().__init__(self.render())

    def render(self, name: Callable[[str], str] = str) -> str:
        """The message with each field named by ``name`` (default: its dotted path)."""
        return self.template.format(*(name(f) for f in self.fields))


def escape(text: str) -> str:
    """``text`` safe inside a :class:`SettingError` template."""
    return text.replace("{", "{{").replace("}", "}}")


def _q(value: object) -> str:
    """``repr(value)`` (its first 80 characters), safe inside a :class:`SettingError` template."""
    text = repr(value)
    return escape(text if len(text) <= 80 else text[:77] + "...")


def _num(x: float) -> str:
    """A bound as people write it: 10, 0.05, 4294967295."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e16 else repr(float(x))


@dataclass(frozen=True)
class Setting:
    """How one field is set from the command line, and what it allows."""

    flag: str
    """The option: ``"--physics-hz"``; for a bool field ``"--x"`` (a flag that sets
    True) or ``"--x/--no-x"``."""
    help: str
    """The option's text in ``--help``."""
    lo: float | None = None
    """Smallest allowed value (inclusive) in the option's unit; None: no bound."""
    hi: float | None = None
    """Largest allowed value (inclusive) in the option's unit; None: no bound."""
    deg: bool = False
    """The option is in degrees (deg/s), the field in radians (rad/s)."""
    choices: tuple[str, ...] = ()
    """The allowed values of a text field; empty: any text."""
    metavar: str | None = None
    """The value's placeholder in ``--help`` (default: its type)."""
    default_text: str | None = None
    """What ``--help`` shows as the default instead of the field's own (where a default
    of None means, e.g., "the imitated autopilot's own")."""
    is_file: bool = False
    """The value names a file."""

    @property
    def name(self) -> str:
        """The option's parameter name: ``--max-tilt-deg`` -> ``max_tilt_deg``."""
        return self.flag.split("/")[0].strip().lstrip("-").replace("-", "_")

    @property
    def option(self) -> str:
        """The option as an error message names it: ``--tilt-compensation``."""
        return self.flag.split("/")[0].strip()

    def to_field(self, value: Any) -> Any:
        """An option value in the field's unit (degrees to radians where :attr:`deg`)."""
        return math.radians(value) if self.deg and value is not None else value

    def to_option(self, value: Any) -> Any:
        """A field value in the option's unit."""
        return math.degrees(value) if self.deg and value is not None else value

    def range_text(self) -> str:
        """The allowed range in the option's unit: ``in [10, 2000]``, ``>= 0``."""
        unit = " deg" if self.deg else ""
        if self.lo is not None and self.hi is not None:
            return f"in [{_num(self.lo)}, {_num(self.hi)}]{unit}"
        if self.lo is not None:
            return f">= {_num(self.lo)}{unit}"
        if self.hi is not None:
            return f"<= {_num(self.hi)}{unit}"
        return "finite"


def option(flag: str, help: str, **kw: Any) -> dict[str, Setting]:
    """Field metadata that makes the field a setting (``kw``: the other :class:`Setting` fields)."""
    return {SETTING_KEY: Setting(flag, help, **kw)}


@dataclass(frozen=True)
class Group:
    """Settings of the fields of a nested dataclass field."""

    settings: Mapping[str, Setting]
    """Nested field name -> its setting."""
    base: Callable[[Mapping[str, Any]], Any] | None = None
    """For a field whose default is None: what to start from when some of its settings are
    given, a function of the other fields' values (e.g. the autopilot's own thrust map)."""


def options(base: Callable[[Mapping[str, Any]], Any] | None = None, **settings: Setting) -> dict[str, Group]:
    """Field metadata naming settings of a nested dataclass field's own fields."""
    return {GROUP_KEY: Group(settings, base)}


@dataclass(frozen=True)
class Entry:
    """One setting of a dataclass, resolved: where it lives, its type and its default."""

    path: str
    """The field's dotted path: ``"physics_hz"``, ``"limits.max_tilt"``."""
    setting: Setting
    """Its option and range."""
    type: Any
    """The field's annotation, resolved (``float``, ``int | None``, ``tuple[float, float, float]``)."""
    default: Any
    """The default in the field's unit; None where it depends on other fields (a group's ``base``)."""

    @property
    def kind(self) -> Any:
        """The annotation without None: ``float | None`` -> ``float``."""
        return _strip_none(self.type)[0]

    @property
    def optional(self) -> bool:
        """Whether the field may hold None."""
        return _strip_none(self.type)[1]

    def problem(self, value: Any) -> str | None:
        """Why ``value`` (in the field's unit) is not allowed, as a template naming the
        field ``{0}``; None if it is."""
        s, kind = self.setting, self.kind
        if value is None:
            return None if self.optional else "{0} must be given"
        if kind is bool:
            return None if isinstance(value, bool) else f"{{0}} must be true or false, got {_q(value)}"
        if kind is str:
            if not isinstance(value, str):
                return f"{{0}} must be text, got {_q(value)}"
            if s.choices and value not in s.choices:
                return f"{{0}} must be one of {', '.join(s.choices)}, got {_q(value)}"
            return None
        if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
            return f"{{0}} must be an integer, got {_q(value)}"
        if kind is float and (isinstance(value, bool) or not isinstance(value, int | float)):
            return f"{{0}} must be a number, got {_q(value)}"
        if kind in (int, float):
            lo = None if s.lo is None else s.to_field(s.lo)  # compared in the field's unit:
            hi = None if s.hi is None else s.to_field(s.hi)  # radians(89.0) is allowed as given
            if not math.isfinite(value) or (lo is not None and value < lo) or (hi is not None and value > hi):
                shown = f" rad ({_num(round(s.to_option(value), 6))} deg)" if s.deg and math.isfinite(value) else ""
                return f"{{0}} must be {s.range_text()}, got {_q(value)}{shown}"
        return None


def _strip_none(tp: Any) -> tuple[Any, bool]:
    if typing.get_origin(tp) in (types.UnionType, typing.Union):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) != 1:
            raise TypeError(f"unsupported union {tp}")
        return args[0], len(args) < len(typing.get_args(tp))
    return tp, False


_HINTS: dict[type, dict[str, Any]] = {}
_ENTRIES: dict[type, tuple[Entry, ...]] = {}


def _hints(cls: type) -> dict[str, Any]:
    """The resolved annotations of ``cls``'s fields (computed once per class)."""
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def entries(cls: type) -> tuple[Entry, ...]:
    """Every setting of dataclass ``cls``, in field order (a group's in its listed order)."""
    if cls not in _ENTRIES:
        _ENTRIES[cls] = _entries(cls)
    return _ENTRIES[cls]


def _entries(cls: type) -> tuple[Entry, ...]:
    out: list[Entry] = []
    for f in dataclasses.fields(cls):
        tp = _hints(cls)[f.name]
        if SETTING_KEY in f.metadata:
            out.append(Entry(f.name, f.metadata[SETTING_KEY], tp, _default(f)))
        elif GROUP_KEY in f.metadata:
            group: Group = f.metadata[GROUP_KEY]
            nested = _strip_none(tp)[0]
            base = _default(f)
            leaf_fields = {g.name: g for g in dataclasses.fields(nested)}
            for leaf, s in group.settings.items():
                if leaf not in leaf_fields:
                    raise TypeError(f"{cls.__name__}.{f.name}: {nested.__name__} has no field {leaf}")
                default = None if base is None else getattr(base, leaf)
                out.append(Entry(f"{f.name}.{leaf}", s, _hints(nested)[leaf], default))
    return tuple(out)


def _get(obj: Any, path: str) -> Any:
    for part in path.split("."):
        if obj is None:
            return None
        obj = getattr(obj, part)
    return obj


def check(obj: Any) -> None:
    """Raise :class:`SettingError` naming the first setting of ``obj`` (a dataclass
    instance) whose value is of the wrong type or out of its range."""
    for e in entries(type(obj)):
        parent = e.path.rpartition(".")[0]
        if parent and _get(obj, parent) is None:
            continue  # a group left None (e.g. the autopilot's own thrust map)
        problem = e.problem(_get(obj, e.path))
        if problem:
            raise SettingError(problem, e.path)


def build(cls: type[T], values: Mapping[str, Any]) -> T:
    """An instance of dataclass ``cls`` from ``values``, keyed by field name or, for the
    settings of a group, by dotted path (``"model.a_theta"``), in the fields' units; the
    others keep their defaults. A group's nested object is the one given whole, else its
    default (or its ``base``), with the fields given by path replaced. Raises
    :class:`SettingError` naming the fields."""
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    leaves = {e.path for e in entries(cls) if "." in e.path}
    unknown = sorted(k for k in values if k not in fields and k not in leaves)
    if unknown:
        raise SettingError("unknown setting {0}", unknown[0])
    kwargs = {k: v for k, v in values.items() if k in fields}
    plain = {n: kwargs.get(n, _default(f)) for n, f in fields.items() if GROUP_KEY not in f.metadata}
    for name, f in fields.items():
        if GROUP_KEY not in f.metadata:
            continue
        group: Group = f.metadata[GROUP_KEY]
        given = {leaf: values[f"{name}.{leaf}"] for leaf in group.settings if f"{name}.{leaf}" in values}
        if not given:
            continue
        paths = [f"{name}.{leaf}" for leaf in given]
        base = kwargs[name] if kwargs.get(name) is not None else _default(f)
        if base is None:
            if group.base is None:
                raise TypeError(f"{cls.__name__}.{name}: a group with default None needs a base")
            base = group.base(plain)
        try:
            kwargs[name] = dataclasses.replace(base, **given)
        except ValueError as err:
            raise SettingError(
                ", ".join(f"{{{i}}}" for i in range(len(paths))) + ": " + escape(str(err)), *paths
            ) from None
    return cls(**kwargs)


# -- the JSON form ---------------------------------------------------------------------------


def to_dict(obj: Any) -> dict[str, Any]:
    """The fields of dataclass instance ``obj`` as JSON values (nested dataclasses as
    objects, tuples as lists)."""
    return {f.name: _encode(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}


def _encode(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return to_dict(v)
    if isinstance(v, tuple | list):
        return [_encode(x) for x in v]
    if v is None or isinstance(v, bool | int | float | str):
        return v
    raise TypeError(f"{type(v).__name__} has no JSON form")


def to_json(obj: Any) -> str:
    """``obj`` (a dataclass instance) as one line of JSON; :func:`from_json` reads it back
    equal. Raises ValueError for a non-finite float (JSON has none)."""
    return json.dumps(to_dict(obj), allow_nan=False, separators=(",", ":"))


def from_json(cls: type[T], text: str) -> T:
    """The instance of dataclass ``cls`` that ``text`` (a JSON object) describes; fields it
    leaves out keep their defaults. Raises :class:`SettingError` naming the field for an
    unknown field, a wrong type, a non-finite number or a value ``cls`` refuses."""
    try:
        data = json.loads(text)  # NaN and Infinity are read, and refused naming their field
    except (ValueError, RecursionError) as err:
        raise SettingError(f"not valid JSON: {escape(str(err))}") from None
    return from_dict(cls, data)


def from_dict(cls: type[T], data: Any, where: str = "") -> T:
    """As :func:`from_json`, from the parsed JSON value; ``where``: the dotted path of
    ``data`` inside its parent, for the messages."""
    if not isinstance(data, dict):
        if where:
            raise SettingError(f"{{0}} must be an object, got {_q(data)}", where)
        raise SettingError(f"the configuration must be a JSON object, got {escape(type(data).__name__)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    for key in data:
        if key not in fields:
            known = ", ".join(fields)
            raise SettingError(f"unknown field {{0}} (known: {escape(known)})", _join(where, str(key)))
    missing = [n for n, f in fields.items() if n not in data and _default(f) is dataclasses.MISSING]
    if missing:
        raise SettingError("{0} is missing", _join(where, missing[0]))
    hints = _hints(cls)
    kw = {name: _decode(hints[name], value, _join(where, name)) for name, value in data.items()}
    try:
        return cls(**kw)
    except SettingError as err:  # the nested class's own check, its paths made ours
        raise SettingError(err.template, *(_join(where, f) for f in err.fields)) from None
    except ValueError as err:
        if where:
            raise SettingError("{0}: " + escape(str(err)), where) from None
        raise SettingError(escape(str(err))) from None


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _decode(tp: Any, value: Any, path: str) -> Any:
    kind, optional = _strip_none(tp)
    if value is None:
        if optional:
            return None
        raise SettingError("{0} must not be null", path)
    if kind is bool:
        if not isinstance(value, bool):
            raise SettingError(f"{{0}} must be true or false, got {_q(value)}", path)
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SettingError(f"{{0}} must be an integer, got {_q(value)}", path)
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SettingError(f"{{0}} must be a number, got {_q(value)}", path)
        try:
            v = float(value)
        except OverflowError:  # an integer beyond the floats
            v = math.inf
        if not math.isfinite(v):
            raise SettingError(f"{{0}} must be finite, got {_q(value)}", path)
        return v
    if kind is str:
        if not isinstance(value, str):
            raise SettingError(f"{{0}} must be text, got {_q(value)}", path)
        return value
    if typing.get_origin(kind) is tuple:
        args = typing.get_args(kind)
        if Ellipsis in args:
            raise TypeError(f"{path}: variable-length tuples have no JSON form here")
        if not isinstance(value, list) or len(value) != len(args):
            raise SettingError(f"{{0}} must be a list of {len(args)} values, got {_q(value)}", path)
        return tuple(_decode(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if dataclasses.is_dataclass(kind):
        return from_dict(kind, value, path)  # type: ignore[arg-type]
    raise TypeError(f"{path}: type {kind} has no JSON form")
