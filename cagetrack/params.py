"""Tunables declared as data: name, unit, range, default, description.

A :class:`ParamStore` holds the current values and refuses a non-finite or out-of-range
value with a clear reason, keeping the old value (ArduPilot ``@Param``, PX4 params.yaml).
Names are at most 16 characters so they fit MAVLink's PARAM_* ``param_id``. Rules between
parameters (:class:`ParamRule`, e.g. a minimum below its maximum) are declared as data too and
checked on every change, all-or-nothing.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cagetrack.errors import CagetrackError, NonFiniteInputError, OutOfRangeError

#: The planes saturation the thesis flies (0.4 rad): the agent's PLANES_LIM_RAD default, and
#: what ground tools assume until a vehicle reports its own. Here, not in vehicle_agent, so
#: the ground station can know it without importing the controllers (python-control, ~1 s).
PLANES_LIMIT_DEFAULT_RAD = 0.4

MAX_NAME_LEN = 16


def _float32(x: float) -> float:
    """``x`` as a MAVLink float (float32) carries it: what a PARAM_SET of ``x`` delivers."""
    return float(np.float32(x))


def valid_param_name(name: str) -> bool:
    """1 to 16 printable ASCII characters: what round-trips through MAVLink's char[16] param_id."""
    return 0 < len(name) <= MAX_NAME_LEN and name.isascii() and name.isprintable()


@dataclass(frozen=True)
class ParamSpec:
    """One tunable.

    Attributes
    ----------
    name : str
        1 to 16 printable ASCII characters (MAVLink's param_id), upper case by convention.
    unit : str
        SI unit, or ``"-"`` for a pure number, ``"enum"`` for a choice.
    minimum, maximum : float
        Inclusive range. A bound's float32 rounding counts as the bound (it is what a
        ground station's PARAM_SET of the bound delivers) and is stored as the bound.
    default : float
    description : str
    integer : bool
        Whether only whole numbers make sense (enums, flags).
    choices : tuple of str
        For enums: the meaning of 0, 1, 2, ...
    """

    name: str
    unit: str
    minimum: float
    maximum: float
    default: float
    description: str
    integer: bool = False
    choices: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        # MAVLink's param_id is char[16]: a longer, non-ASCII or control-character name would not round-trip
        if not valid_param_name(self.name):
            raise CagetrackError(f"parameter name {self.name!r} must be 1..{MAX_NAME_LEN} printable ASCII chars")
        if not self.minimum <= self.default <= self.maximum:
            raise CagetrackError(f"{self.name}: default {self.default} outside its range")

    def validate(self, value: float) -> float:
        """Return ``value`` as accepted, or raise with the reason it is refused."""
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise NonFiniteInputError(f"{self.name}: {value!r} is not a number") from None
        except OverflowError:  # an integer beyond any float
            raise OutOfRangeError(f"{self.name}: {value} {self.unit} outside [{self.minimum:g}, {self.maximum:g}]"
                                  ) from None
        if not math.isfinite(value):
            raise NonFiniteInputError(f"{self.name}: {value} is not finite")
        lo = min(self.minimum, _float32(self.minimum))
        hi = max(self.maximum, _float32(self.maximum))
        if not lo <= value <= hi:
            raise OutOfRangeError(
                f"{self.name}: {value:g} {self.unit} outside [{self.minimum:g}, {self.maximum:g}]"
            )
        value = min(max(value, self.minimum), self.maximum)  # a bound's float32 rounding is the bound
        if self.integer and value != round(value):
            raise OutOfRangeError(f"{self.name}: {value:g} must be a whole number")
        return value


@dataclass(frozen=True)
class ParamRule:
    """An order two parameters must keep: ``low`` below ``high`` (at most, unless ``strict``).

    Attributes
    ----------
    low, high : str
        Parameter names.
    strict : bool
        ``low < high`` if True, else ``low <= high``.
    when : tuple of str
        The parameters whose change checks the rule (both when empty). A target kept inside
        limits names only the target: setting it outside is refused, but tightening the limits
        past it never is (it is refused where it is used, with the limits of that moment).
    why : str
        What would break, said in the refusal.
    """

    low: str
    high: str
    strict: bool = False
    when: tuple[str, ...] = ()
    why: str = ""

    @property
    def names(self) -> tuple[str, ...]:
        """The parameters whose change checks the rule."""
        return self.when or (self.low, self.high)

    def broken(self, values: Mapping[str, float], units: Mapping[str, str]) -> str | None:
        """Why ``values`` break the rule, or None when they keep it."""
        lo, hi = values[self.low], values[self.high]
        if lo < hi or (lo == hi and not self.strict):
            return None
        order = "below" if self.strict else "at most"

        def quantity(name: str, value: float) -> str:
            unit = units.get(name, "-")
            return f"{name} {value:g}" + ("" if unit in ("-", "", "enum", "bool") else f" {unit}")

        text = f"{quantity(self.low, lo)} must be {order} {quantity(self.high, hi)}"
        return f"{text}: {self.why}" if self.why else text


class ParamStore(Mapping[str, float]):
    """Current values of a set of :class:`ParamSpec`, validated on every set.

    Parameters
    ----------
    specs : iterable of ParamSpec
    values : mapping of str to float, optional
        Set over the defaults all together (:meth:`update`): the rules see them as one change.
    rules : iterable of ParamRule
        Checked on :meth:`set`, :meth:`update` and :meth:`load_toml`; a change that breaks one
        is refused with the reason and changes nothing.
    """

    def __init__(self, specs: Iterable[ParamSpec], values: Mapping[str, float] | None = None,
                 rules: Iterable[ParamRule] = ()):
        self.specs: dict[str, ParamSpec] = {}
        for spec in specs:
            if spec.name in self.specs:
                raise CagetrackError(f"parameter {spec.name} declared twice")
            self.specs[spec.name] = spec
        self.rules = tuple(rules)
        for rule in self.rules:
            for name in (rule.low, rule.high, *rule.when):
                self.spec(name)  # a rule on an undeclared name is a declaration error
        self._values = {name: spec.default for name, spec in self.specs.items()}
        self.update(values or {})

    def _check_rules(self, candidate: Mapping[str, float], changed: Iterable[str]) -> None:
        changed = set(changed)
        units = {name: spec.unit for name, spec in self.specs.items()}
        for rule in self.rules:
            if changed.intersection(rule.names) and (why := rule.broken(candidate, units)) is not None:
                raise OutOfRangeError(why)

    def update(self, values: Mapping[str, float]) -> list[str]:
        """Validate and store several values as one change; all-or-nothing.

        Returns
        -------
        list of str
            Names that were set.
        """
        staged = {name: self.spec(name).validate(value) for name, value in values.items()}
        self._check_rules({**self._values, **staged}, staged)
        self._values.update(staged)
        return list(staged)

    def spec(self, name: str) -> ParamSpec:
        """The declaration of ``name``; unknown names raise with the known ones listed."""
        try:
            return self.specs[name]
        except KeyError:
            close = difflib.get_close_matches(name, self.specs, n=1)
            hint = f"; did you mean {close[0]}?" if close else ""
            raise CagetrackError(f"unknown parameter {name!r}{hint} (known: {', '.join(self.specs)})") from None

    def set(self, name: str, value: float) -> float:
        """Validate and store; on refusal the old value stays."""
        accepted = self.spec(name).validate(value)
        self._check_rules({**self._values, name: accepted}, (name,))
        self._values[name] = accepted
        return accepted

    def __getitem__(self, name: str) -> float:
        self.spec(name)
        return self._values[name]

    def __contains__(self, name: object) -> bool:
        # Mapping's own `in` and `get` catch only KeyError; unknown names raise CagetrackError here
        return name in self.specs

    def get(self, name: str, default: float | None = None) -> float | None:  # type: ignore[override]
        """The value of ``name``, or ``default`` for a name not declared."""
        return self._values[name] if name in self.specs else default

    def __iter__(self) -> Iterator[str]:
        return iter(self.specs)

    def __len__(self) -> int:
        return len(self.specs)

    def copy(self) -> ParamStore:
        """An independent store with the same specs and values."""
        store = ParamStore(self.specs.values(), rules=self.rules)
        store._values = dict(self._values)  # already valid together: no re-check (and no order to get wrong)
        return store

    def to_toml(self) -> str:
        """The values as a TOML ``[params]`` table, with unit and description comments."""
        lines = ["[params]"]
        for name, spec in self.specs.items():
            lines.append(f"{name} = {self._values[name]!r}  # {spec.unit}: {spec.description}")
        return "\n".join(lines) + "\n"

    def load_toml(self, path: str | Path) -> list[str]:
        """Set every value of a ``[params]`` table as one change (:meth:`update`); all-or-nothing.

        Returns
        -------
        list of str
            Names that were set.
        """
        p = Path(path)
        if not p.is_file():
            raise CagetrackError(f"parameter file not found: {p}")
        try:
            table = tomllib.loads(p.read_text(encoding="utf-8")).get("params", {})
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise CagetrackError(f"cannot parse {p}: {exc}") from exc
        if not isinstance(table, dict):
            raise CagetrackError(f"{p}: params must be a [params] table, not {type(table).__name__}")
        try:
            return self.update(table)
        except CagetrackError as exc:
            raise type(exc)(f"{p}: {exc}") from exc
