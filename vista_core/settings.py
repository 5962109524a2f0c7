"""Settings records: typed, bounded fields, validated when a record is built -- pydantic models.

What the scoring path is configured by (pre-check thresholds, replay and IK, placement, retiming,
score curves, robot specs). Each is a pydantic model with keyword fields::

    class RetimeParams(Settings):
        k_max: float = setting(3.0, ge=1.0, le=20.0, description="largest slow-down factor tried")

The same class is a Prefect flow parameter (its form drawn from the fields' titles, descriptions and
bounds), a YAML robot spec and what the replay reads. Inputs are read in pydantic's lax mode (an
int for a float becomes a float, an integral float for an int an int, a list for a tuple a tuple);
floats must be finite; unknown keys of a mapping are ignored. A bad value raises
:class:`SettingsError` (a ``ValueError``) naming the field, e.g. ``EmbodimentSpec.controller[0].kp:
must be > 0, got -1``. Cross-field rules go in :meth:`Settings.check`.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticUndefined


class SettingsError(ValueError):
    """A setting that is missing, of the wrong type or out of its bounds (the message names it)."""


def setting(default: Any = PydanticUndefined, *, default_factory: Any = None, gt: float | None = None,
            ge: float | None = None, lt: float | None = None, le: float | None = None, min_length: int | None = None,
            pattern: str | None = None, title: str | None = None, description: str | None = None,
            form: bool = True) -> Any:
    """A field of a :class:`Settings`: its default (or ``default_factory``), bounds (``gt``/``ge``/
    ``lt``/``le`` on a number, ``min_length`` on a list, ``pattern`` a regular expression a string
    must match), the ``title`` and ``description`` a form shows; ``form=False``: not shown in a
    form (set by the program, e.g. a run's diagnostics switch)."""
    kw: dict[str, Any] = {k: v for k, v in (("gt", gt), ("ge", ge), ("lt", lt), ("le", le), ("min_length", min_length),
                                            ("pattern", pattern), ("title", title), ("description", description))
                          if v is not None}
    if default_factory is not None:
        kw["default_factory"] = default_factory
    if not form:
        kw["json_schema_extra"] = {_HIDDEN: True}
    return Field(default, **kw) if default_factory is None else Field(**kw)


_HIDDEN = "x-vista-hidden"


class Settings(BaseModel):
    """Base of a settings record (see the module's docstring)."""

    model_config = ConfigDict(allow_inf_nan=False, extra="ignore", revalidate_instances="never")

    def __init__(self, /, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise SettingsError(_message(type(self).__name__, exc)) from None

    @model_validator(mode="after")
    def _rules(self) -> "Settings":
        self.check()
        return self

    def check(self) -> None:
        """Rules across fields; raise ``ValueError`` (with what is wrong) when one fails."""

    @classmethod
    def model_validate(cls, obj: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        """``obj`` itself if it is one, else a record built from the mapping ``obj``."""
        if isinstance(obj, cls):
            return obj
        if not isinstance(obj, Mapping):
            raise SettingsError(f"{cls.__name__}: expected a mapping of its fields, got {type(obj).__name__}")
        try:
            return super().model_validate(obj, **kwargs)
        except ValidationError as exc:
            raise SettingsError(_message(cls.__name__, exc)) from None

    def model_copy(self, *, update: Mapping[str, Any] | None = None, deep: bool = False) -> Any:  # type: ignore[override]
        """A copy with the fields in ``update`` replaced, validated as when built."""
        out = copy.deepcopy(self) if deep else self
        return type(self)(**{**{k: getattr(out, k) for k in type(self).model_fields}, **dict(update or {})})

    @classmethod
    def __get_pydantic_json_schema__(cls, core_schema: Any, handler: Any) -> Any:
        """The run form: the fields marked ``form=False`` left out."""
        schema = handler(core_schema)
        target = handler.resolve_ref_schema(schema)
        props = target.get("properties", {})
        for name in [n for n, p in props.items() if p.pop(_HIDDEN, False)]:
            del props[name]
            if name in target.get("required", []):
                target["required"].remove(name)
        return schema


_EXPECTED = {"float_parsing": "a number", "float_type": "a number", "int_parsing": "a whole number",
             "int_type": "a whole number", "int_from_float": "a whole number", "bool_parsing": "true or false",
             "bool_type": "true or false", "string_type": "text", "list_type": "a list", "tuple_type": "a list",
             "dict_type": "a mapping", "model_type": "a mapping", "model_attributes_type": "a mapping"}
_BOUND_WORDS = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"), "less_than": ("<", "lt"),
                "less_than_equal": ("<=", "le")}


def _message(name: str, exc: ValidationError) -> str:
    """The first error of ``exc`` as one line: where (``Record.field[0].sub``) and what."""
    err = exc.errors(include_url=False)[0]
    loc = list(err.get("loc", ()))
    kind, ctx, got = err.get("type", ""), err.get("ctx") or {}, err.get("input")
    if kind == "missing" and loc:
        field = loc.pop()
        return f"{_where(name, loc)}: missing {field}"
    where = _where(name, loc)
    if kind in _BOUND_WORDS:
        word, key = _BOUND_WORDS[kind]
        bound = ctx.get(key)
        return f"{where}: must be {word} {bound:g}, got {got!r}" if isinstance(bound, (int, float)) else \
            f"{where}: must be {word} {bound}, got {got!r}"
    if kind in _EXPECTED:
        return f"{where}: expected {_EXPECTED[kind]}, got {got!r}"
    if kind == "too_short":
        return f"{where}: needs at least {ctx.get('min_length')} item(s), got {ctx.get('actual_length')}"
    if kind == "string_pattern_mismatch":
        return f"{where}: {got!r} does not match {ctx.get('pattern')}"
    if kind == "literal_error":
        return f"{where}: must be one of {str(ctx.get('expected', '')).replace(' or ', ', ')}, got {got!r}"
    if kind == "finite_number":
        return f"{where}: must be a finite number, got {got!r}"
    msg = str(err.get("msg", "")).removeprefix("Value error, ")
    return f"{where}: {msg}" + ("" if kind == "value_error" or isinstance(got, Mapping) else f", got {got!r}")


def _where(name: str, loc: list[Any]) -> str:
    out = name
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part == "[key]":
            out += " key"
        else:
            out += f".{part}"
    return out
