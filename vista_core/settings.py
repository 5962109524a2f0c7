"""Settings records: typed, bounded fields, validated when a record is built.

What the scoring path is configured by (pre-check thresholds, replay and IK, placement, retiming,
score curves, robot specs). Each is a keyword-only dataclass::

    class RetimeParams(Settings):
        k_max: float = setting(3.0, ge=1.0, le=20.0, description="largest slow-down factor tried")

Field types: ``bool``, ``int``, ``float``, ``str``, ``Literal[...]``, ``X | None``, fixed or
``tuple[X, ...]`` tuples, ``list[X]``, ``dict[K, V]`` and other :class:`Settings` (from a mapping).
Inputs are read as pydantic's lax mode reads them: an int for a float becomes a float, an integral
float for an int an int, a list for a tuple a tuple; floats must be finite; unknown keys of a
mapping are ignored. A bad value raises :class:`SettingsError` (a ``ValueError``) naming the field.
Cross-field rules go in :meth:`Settings.check`.

No pydantic here: a fresh ``vista score`` would spend ~0.13 s importing it and building its
models, a quarter of its fixed cost. Pydantic -- Prefect's parameter forms and their validation --
takes these types through :meth:`Settings.__get_pydantic_core_schema__`: a pydantic model of the
same fields, titles, descriptions and bounds, built on first use.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import operator
import re
import types
import typing
from collections.abc import Mapping
from typing import Any, ClassVar, Literal, Union, get_args, get_origin

_BOUNDS = (("gt", operator.gt, ">"), ("ge", operator.ge, ">="), ("lt", operator.lt, "<"), ("le", operator.le, "<="))
_TRUE = {"true", "1", "yes", "on", "t", "y"}
_FALSE = {"false", "0", "no", "off", "f", "n"}


class SettingsError(ValueError):
    """A setting that is missing, of the wrong type or out of its bounds (the message names it)."""


def setting(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING, gt: float | None = None,
            ge: float | None = None, lt: float | None = None, le: float | None = None, min_length: int | None = None,
            pattern: str | None = None, title: str | None = None, description: str | None = None,
            form: bool = True) -> Any:
    """A field of a :class:`Settings`: its default (or ``default_factory``), bounds (``gt``/``ge``/
    ``lt``/``le`` on a number, ``min_length`` on a list, ``pattern`` a regular expression a string
    must match), the ``title`` and ``description`` a form shows; ``form=False``: not shown in a
    form (set by the program, e.g. a run's diagnostics switch)."""
    meta = {k: v for k, v in (("gt", gt), ("ge", ge), ("lt", lt), ("le", le), ("min_length", min_length),
                              ("pattern", pattern), ("title", title), ("description", description)) if v is not None}
    if not form:
        meta["form"] = False
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


@typing.dataclass_transform(kw_only_default=True, field_specifiers=(setting,))
class Settings:
    """Base of a settings record (see the module's docstring)."""

    _hints: ClassVar[dict[str, Any] | None] = None
    _pydantic: ClassVar[Any] = None
    _doc: ClassVar[str | None] = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls._hints = None
        cls._pydantic = None
        cls._doc = cls.__dict__.get("__doc__")  # its own; dataclasses writes the signature where there is none
        dataclasses.dataclass(cls, kw_only=True)

    def __post_init__(self) -> None:
        hints = type(self)._types()
        name = type(self).__name__
        for f in dataclasses.fields(self):
            where = f"{name}.{f.name}"
            value = _coerce(getattr(self, f.name), hints[f.name], where)
            _check_bounds(value, f.metadata, where)
            object.__setattr__(self, f.name, value)
        try:
            self.check()
        except SettingsError:
            raise
        except ValueError as exc:
            raise SettingsError(f"{name}: {exc}") from None

    def check(self) -> None:
        """Rules across fields; raise ``ValueError`` (with what is wrong) when one fails."""

    @classmethod
    def _types(cls) -> dict[str, Any]:
        if cls._hints is None:  # annotations are strings (``from __future__ import annotations``): resolved once
            cls._hints = typing.get_type_hints(cls)
        return cls._hints

    @classmethod
    def model_validate(cls, obj: Any) -> Any:
        """``obj`` itself if it is one, else a record built from the mapping ``obj``."""
        if isinstance(obj, cls):
            return obj
        return _build(cls, obj, cls.__name__)

    def model_dump(self, *, mode: str = "python", exclude: set[str] | None = None) -> dict[str, Any]:
        """The fields as a dict, nested records as dicts; ``mode="json"``: tuples as lists too."""
        return {f.name: _dump(getattr(self, f.name), mode) for f in dataclasses.fields(self)
                if not exclude or f.name not in exclude}

    def model_copy(self, *, update: Mapping[str, Any] | None = None, deep: bool = False) -> Any:
        """A copy with the fields in ``update`` replaced (validated as when built)."""
        out = copy.deepcopy(self) if deep else self
        return dataclasses.replace(out, **dict(update or {}))

    @classmethod
    def __get_pydantic_core_schema__(cls, source: Any, handler: Any) -> Any:
        """For pydantic (Prefect's flow parameters): a mapping is validated by a pydantic model of
        the same fields and bounds, then built into this record; a record is re-validated the same
        way; the JSON schema (a run form) is that model's; serialized as :meth:`model_dump`."""
        from pydantic_core import core_schema as cs

        inner = handler.generate_schema(cls._pydantic_model())
        to_record = cs.no_info_after_validator_function(lambda m: cls(**{k: getattr(m, k) for k in type(m).model_fields}),
                                                        inner)
        python = cs.no_info_before_validator_function(lambda v: v.model_dump() if isinstance(v, cls) else v, to_record)
        return cs.json_or_python_schema(
            json_schema=to_record, python_schema=python,
            serialization=cs.plain_serializer_function_ser_schema(
                lambda v, info: v.model_dump(mode="json" if info.mode_is_json() else "python"), info_arg=True))

    @classmethod
    def _pydantic_model(cls) -> Any:
        if cls.__dict__.get("_pydantic") is None:
            from pydantic import ConfigDict, Field, create_model
            from pydantic.json_schema import SkipJsonSchema

            hints = cls._types()
            fields: dict[str, Any] = {}
            for f in dataclasses.fields(cls):
                meta = dict(f.metadata)
                shown = meta.pop("form", True)
                if f.default is not dataclasses.MISSING:
                    meta["default"] = f.default
                elif f.default_factory is not dataclasses.MISSING:
                    meta["default_factory"] = f.default_factory
                fields[f.name] = (hints[f.name] if shown else SkipJsonSchema[hints[f.name]], Field(**meta))
            model = create_model(cls.__name__, __config__=ConfigDict(allow_inf_nan=False), __doc__=cls._doc,
                                 __module__=cls.__module__, **fields)
            cls._pydantic = model
        return cls._pydantic


def _build(cls: type[Settings], obj: Any, where: str) -> Settings:
    if not isinstance(obj, Mapping):
        raise SettingsError(f"{where}: expected a mapping of {cls.__name__}'s fields, got {type(obj).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    missing = [f.name for f in dataclasses.fields(cls) if f.name not in obj
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise SettingsError(f"{where}: missing {', '.join(missing)}")
    kwargs = {k: v for k, v in obj.items() if k in names}
    if where == cls.__name__:
        return cls(**kwargs)
    try:  # a nested record: where in the outer one it sits
        return cls(**kwargs)
    except SettingsError as exc:
        raise SettingsError(f"{where}: {exc}") from None


def _coerce(v: Any, tp: Any, where: str) -> Any:
    """``v`` as type ``tp`` (see the module's docstring), or :class:`SettingsError`."""
    origin = get_origin(tp)
    if tp is Any:
        return v
    if origin is Union or origin is types.UnionType:
        args = get_args(tp)
        if v is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(v, arg, where)
            except SettingsError as exc:
                errors.append(exc)
        if len(errors) == 1:
            raise errors[0]
        raise SettingsError(f"{where}: {v!r} is none of {', '.join(_name(a) for a in args)}")
    if origin is Literal:
        allowed = get_args(tp)
        if isinstance(v, (str, int)) and not isinstance(v, bool) and v in allowed:
            return v
        raise SettingsError(f"{where}: must be one of {', '.join(map(repr, allowed))}, got {v!r}")
    if tp is bool:
        if isinstance(v, bool):
            return v
        if isinstance(v, int) and v in (0, 1):
            return bool(v)
        if isinstance(v, str) and v.strip().lower() in _TRUE | _FALSE:
            return v.strip().lower() in _TRUE
        raise SettingsError(f"{where}: expected true or false, got {v!r}")
    if tp is int:
        if isinstance(v, int) and not isinstance(v, bool):
            return v
        if isinstance(v, float) and math.isfinite(v) and v.is_integer():
            return int(v)
        if isinstance(v, str) and re.fullmatch(r"\s*[+-]?\d+\s*", v):
            return int(v)
        raise SettingsError(f"{where}: expected a whole number, got {v!r}")
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float, str)):
            raise SettingsError(f"{where}: expected a number, got {v!r}")
        try:
            x = float(v)
        except ValueError:
            raise SettingsError(f"{where}: expected a number, got {v!r}") from None
        if not math.isfinite(x):
            raise SettingsError(f"{where}: must be a finite number, got {v!r}")
        return x
    if tp is str:
        if isinstance(v, str):
            return v
        raise SettingsError(f"{where}: expected text, got {v!r}")
    if isinstance(tp, type) and issubclass(tp, Settings):
        return v if isinstance(v, tp) else _build(tp, v, where)
    if origin in (tuple, list):
        if isinstance(v, (str, bytes, Mapping)) or not isinstance(v, (list, tuple)):
            raise SettingsError(f"{where}: expected a list, got {v!r}")
        args = get_args(tp)
        if origin is list:
            return [_coerce(x, args[0], f"{where}[{i}]") for i, x in enumerate(v)]
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(x, args[0], f"{where}[{i}]") for i, x in enumerate(v))
        if len(v) != len(args):
            raise SettingsError(f"{where}: expected {len(args)} values, got {len(v)}")
        return tuple(_coerce(x, a, f"{where}[{i}]") for i, (x, a) in enumerate(zip(v, args)))
    if origin is dict:
        if not isinstance(v, Mapping):
            raise SettingsError(f"{where}: expected a mapping, got {v!r}")
        kt, vt = get_args(tp)
        return {_coerce(k, kt, f"{where} key"): _coerce(x, vt, f"{where}[{k!r}]") for k, x in v.items()}
    raise TypeError(f"{where}: unsupported settings type {tp!r}")


def _check_bounds(v: Any, meta: Mapping[str, Any], where: str) -> None:
    if v is None:
        return
    for key, op, word in _BOUNDS:
        if key in meta and not op(v, meta[key]):
            raise SettingsError(f"{where}: must be {word} {meta[key]:g}, got {v!r}")
    if "min_length" in meta and len(v) < meta["min_length"]:
        raise SettingsError(f"{where}: needs at least {meta['min_length']} item(s), got {len(v)}")
    if "pattern" in meta and not re.search(meta["pattern"], v):
        raise SettingsError(f"{where}: {v!r} does not match {meta['pattern']}")


def _dump(v: Any, mode: str) -> Any:
    if isinstance(v, Settings):
        return v.model_dump(mode=mode)
    if isinstance(v, tuple):
        items = [_dump(x, mode) for x in v]
        return items if mode == "json" else tuple(items)
    if isinstance(v, list):
        return [_dump(x, mode) for x in v]
    if isinstance(v, dict):
        return {k: _dump(x, mode) for k, x in v.items()}
    return v


def _name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or repr(tp)
