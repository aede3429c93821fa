"""The registry of this package's pymeshlab filters: names, one-line help, typed parameters.

pymeshlab cannot register Python filters (its filter list comes from compiled
MeshLab plugins), so our filters live in :data:`FILTERS` and
:class:`~meshlab_arap_sphere.meshlab.meshset.MeshSet` dispatches to them.
Parameters that are mapping or cleaning options are derived from
:mod:`meshlab_arap_sphere.options` (:func:`option_params`), so their
defaults, limits and help are those of the API and the command line.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pymeshlab

from ..errors import FilterScriptError
from ..options import OptionSpec

__all__ = ["Param", "FilterSpec", "FILTERS", "register", "option_params"]


@dataclasses.dataclass(frozen=True)
class Param(OptionSpec):
    """One filter parameter: an :class:`~meshlab_arap_sphere.options.OptionSpec` checked
    the pymeshlab way.

    ``kind`` is 'bool', 'int', 'float', 'str', 'enum' (``choices``) or
    'length' (``pymeshlab.PercentageValue`` / ``pymeshlab.PureValue``;
    100 % = the current mesh's bounding-box diagonal).
    """

    def type_string(self):
        return {"bool": "bool", "int": "int", "float": "float", "str": "str",
                "enum": "str", "length": "PercentageValue"}[self.kind]

    def default_string(self):
        if self.kind == "length":
            if isinstance(self.default, pymeshlab.PercentageValue):
                return f"{self.default.value():g}%"
            return f"PureValue({self.default.value():g})"
        if self.kind in ("str", "enum"):
            return repr(self.default)
        return str(self.default)

    def coerce(self, value, filter_name):
        """Check ``value`` and return it in canonical form; raise FilterScriptError."""
        def bad(why):
            return FilterScriptError(f"{filter_name}: parameter {self.name}={value!r}: {why}")

        if self.kind == "bool":
            if not isinstance(value, (bool, np.bool_)):
                raise bad("expected a bool")
            return bool(value)
        if self.kind in ("str", "enum"):
            return self._coerce_text(value, bad)
        if self.kind == "length":
            if not isinstance(value, (pymeshlab.PercentageValue, pymeshlab.PureValue)):
                raise bad("expected pymeshlab.PercentageValue(...) or pymeshlab.PureValue(...) "
                          "(a bare number is ambiguous)")
            number = value.value()
            if not np.isfinite(number) or number < 0:
                raise bad("expected a finite length >= 0")
            return value
        if isinstance(value, (bool, np.bool_)):
            raise bad(f"expected {'an int' if self.kind == 'int' else 'a float'}")
        if self.kind == "int":
            if not isinstance(value, (int, np.integer)):
                raise bad("expected an int")
            value = int(value)
        else:
            if not isinstance(value, (int, float, np.number)):
                raise bad("expected a float")
            value = float(value)
            if not np.isfinite(value):
                raise bad("expected a finite number")
        if not self._within(value):
            raise bad(f"must be {self._limit_broken(value)}")
        return value

    def _coerce_text(self, value, bad):
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool) and self.kind == "enum":
            if not 0 <= value < len(self.choices):          # enum index, as pymeshlab allows
                raise bad(f"enum index out of range 0..{len(self.choices) - 1}")
            return self.choices[int(value)]
        if not isinstance(value, str):
            raise bad("expected a str")
        if self.kind == "enum" and value not in self.choices:
            raise bad(f"expected one of {', '.join(map(repr, self.choices))}")
        return value

    def _limit_broken(self, value):
        """The bound ``value`` breaks, in words ('>= 1', '< 1', ...)."""
        low = self.minimum
        if low is not None and (value <= low if self.min_open else value < low):
            return f"{'>' if self.min_open else '>='} {low:g}"
        return f"{'<' if self.max_open else '<='} {self.maximum:g}"


def option_params(options_class, names=None):
    """Filter parameters of the options ``names`` of ``options_class`` (default: every
    option the plugin exposes), with their defaults, limits and help."""
    specs = {spec.name: spec for spec in options_class.specs()}
    chosen = names if names is not None else [n for n, s in specs.items() if s.plugin]
    return [Param(**dataclasses.asdict(specs[name])) for name in chosen]


@dataclasses.dataclass(frozen=True)
class FilterSpec:
    """A registered filter: its name, help, parameters and the function that runs it."""

    name: str
    help: str
    params: tuple
    function: object

    def param(self, name):
        for p in self.params:
            if p.name == name:
                return p
        return None

    def resolve(self, kwargs):
        """Defaults filled in and every value checked; raise FilterScriptError."""
        known = {p.name for p in self.params}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise FilterScriptError(
                f"{self.name}: unknown parameter {unknown[0]!r}; parameters are "
                f"{', '.join(p.name for p in self.params) or '(none)'}")
        return {p.name: p.coerce(kwargs[p.name], self.name) if p.name in kwargs else p.default
                for p in self.params}


#: name -> FilterSpec, in registration order.
FILTERS: dict = {}


def register(name, help, params=()):
    """Decorator: register ``function(ms, **params)`` as the filter ``name``."""
    def decorate(function):
        FILTERS[name] = FilterSpec(name, help, tuple(params), function)
        return function
    return decorate
