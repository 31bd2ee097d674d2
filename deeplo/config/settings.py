"""Typed settings: a dataclass field's type, range, choices and help in one place, checked wherever a value enters.

A field declared with `setting` carries a `Spec`. `check` (called from a dataclass's ``__post_init__``)
coerces and checks every such field; `checked` checks one value the same way (the catalog's recipes and
sections); `pipelines.train` builds its options from the same specs. An int where a float is expected
becomes a float; a float must be finite; a number must lie in its range; a string must be one of its
choices. Errors are one line naming the setting (`ValueError`); `closest` suggests the nearest valid key.
"""

from __future__ import annotations

import difflib
import functools
import math
import types
import typing
from dataclasses import MISSING, Field, dataclass, field, fields
from typing import Any


@dataclass(frozen=True)
class Spec:
    """What a setting accepts besides its type: a numeric range, a set of strings, the help text."""

    help: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False  # low itself excluded
    choices: tuple[str, ...] = ()
    recipe: bool = True  # a catalog recipe may set it (run-only settings, such as out or seed, may not)

    def range_text(self) -> str:
        if self.low is not None and self.high is not None:
            return f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}]"
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        return f"<= {self.high:g}"

    def in_range(self, value: float) -> bool:
        above = self.low is None or (value > self.low if self.low_open else value >= self.low)
        return above and (self.high is None or value <= self.high)


def setting(
    default: Any = MISSING,
    help: str = "",
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    choices: tuple[str, ...] = (),
    recipe: bool = True,
    factory: Any = MISSING,
) -> Any:
    """A dataclass field with its `Spec` (``factory``: a default factory instead of a default)."""
    metadata = {"spec": Spec(help, low, high, low_open, tuple(choices), recipe)}
    return field(default=default, default_factory=factory, metadata=metadata)


def spec(cls: type, name: str) -> Spec | None:
    """The `Spec` of field ``name`` of dataclass ``cls`` (None for a plain field)."""
    return cls.__dataclass_fields__[name].metadata.get("spec")


def specified(cls: type) -> list[Field]:
    """The fields of ``cls`` declared with `setting`, in order."""
    return [f for f in fields(cls) if "spec" in f.metadata]


@functools.cache
def field_type(cls: type, name: str) -> Any:
    """The resolved type annotation of field ``name`` of ``cls``."""
    return typing.get_type_hints(cls)[name]


def optional_inner(kind: Any) -> tuple[Any, bool]:
    """``(X, True)`` for ``X | None``, else ``(kind, False)``."""
    if typing.get_origin(kind) in (types.UnionType, typing.Union) and type(None) in typing.get_args(kind):
        (inner,) = [a for a in typing.get_args(kind) if a is not type(None)]
        return inner, True
    return kind, False


def check(instance: Any) -> None:
    """Coerce and check every `setting` field of a dataclass instance in place (frozen ones too)."""
    cls = type(instance)
    for f in specified(cls):
        value = checked(cls, f.name, getattr(instance, f.name))
        object.__setattr__(instance, f.name, value)


def checked(cls: type, name: str, value: Any, where: str | None = None) -> Any:
    """``value`` as field ``name`` of ``cls`` takes it (ints as floats where floats are expected); a ValueError
    naming ``where`` (default: the field's name) when it does not fit."""
    return _coerce(field_type(cls, name), value, spec(cls, name) or Spec(), where or name)


def closest(key: str, valid: typing.Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the valid key nearest to ``key``, or an empty string."""
    match = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.5)
    return f" (did you mean {match[0]!r}?)" if match else ""


def _coerce(kind: Any, value: Any, rule: Spec, where: str) -> Any:
    inner, optional = optional_inner(kind)
    if optional and value is None:
        return None
    if typing.get_origin(inner) is tuple:
        arguments = typing.get_args(inner)
        if not isinstance(value, list | tuple) or (arguments[-1] is not Ellipsis and len(value) != len(arguments)):
            size = "" if arguments[-1] is Ellipsis else f"{len(arguments)} "
            raise ValueError(f"{where} must be a list of {size}values, got {value!r}")
        kinds = arguments[:1] * len(value) if arguments[-1] is Ellipsis else arguments
        if not kinds:
            raise ValueError(f"{where} must not be empty")
        return tuple(_coerce(k, v, rule, f"{where}[{i}]") for i, (k, v) in enumerate(zip(kinds, value, strict=True)))
    if inner is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        return value
    if inner is str:
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {value!r}")
        if rule.choices and value not in rule.choices:
            raise ValueError(
                f"{where} must be one of {', '.join(rule.choices)}, got {value!r}{closest(value, rule.choices)}"
            )
        return value
    if inner is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where} must be an integer, got {value!r}")
    elif inner is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{where} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{where} must be a finite number, got {value!r}")
    else:  # nested dataclasses and group lists: checked by their own classes
        return value
    if (rule.low is not None or rule.high is not None) and not rule.in_range(value):
        raise ValueError(f"{where} must be {rule.range_text()}, got {value!r}")
    return value
