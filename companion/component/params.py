"""The companion's parameters as the MAVLink parameter protocol sees them: names, types, limits, values.

Pure: no I/O. :class:`ParamTable` validates a PARAM_SET value and asks an ``apply`` hook (the service)
whether it can take it; the table keeps the value only when both agree.

Encoding: PARAM_VALUE.param_value is a float for every type. Integers are C-cast (the value as a float,
``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``, as ArduPilot does; MAVProxy and QGroundControl decode it so
for a component whose autopilot is not PX4). Only REAL32 and INT32 are used (int32 and float32 are exact
in a float for every value these parameters take).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from companion.mavlink.dialect import mavlink as mav

REAL32 = mav.MAV_PARAM_TYPE_REAL32
INT32 = mav.MAV_PARAM_TYPE_INT32
NAME_MAX = 16
#: every MAV_PARAM_TYPE a PARAM_SET may declare (1..10); anything else is refused
VALID_TYPES = frozenset(range(1, 11))


@dataclass(frozen=True)
class ParamSpec:
    """One parameter. ``choices``: names of the values 0..n-1 of an enumerated INT32 parameter."""

    name: str
    param_type: int
    low: float
    high: float
    default: float
    unit: str = ""
    doc: str = ""
    choices: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not 1 <= len(self.name) <= NAME_MAX or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r}: 1..{NAME_MAX} ASCII characters")
        if self.param_type not in (REAL32, INT32):
            raise ValueError(f"{self.name}: only REAL32 and INT32 are used")
        if self.check(self.default):
            raise ValueError(
                f"{self.name}: default {self.default!r} is not valid: {self.check(self.default)}"
            )

    def check(self, value: float) -> str:
        """'' when ``value`` is valid for this parameter, else why not."""
        if not math.isfinite(value):
            return f"{self.name}: value must be a finite number, got {value!r}"
        if self.param_type == INT32 and value != math.floor(value):
            return f"{self.name}: an integer parameter, got {value:g}"
        if not self.low <= value <= self.high:
            lo, hi = self._show(self.low), self._show(self.high)
            return f"{self.name}: {value:g} out of range [{lo}, {hi}]{' ' + self.unit if self.unit else ''}"
        return ""

    def _show(self, v: float) -> str:
        return f"{v:g}"

    def describe(self, value: float) -> str:
        """The value as an operator reads it (the choice's name for an enumeration)."""
        if self.choices and 0 <= int(value) < len(self.choices):
            return f"{int(value)} ({self.choices[int(value)]})"
        return f"{value:g}{' ' + self.unit if self.unit else ''}"


#: apply(name, value) -> '' when the service took the value, else why it refused
ApplyHook = Callable[[str, float], str]


class ParamTable:
    """Parameters in a fixed order (the index of PARAM_VALUE); values kept here."""

    def __init__(self, specs: Sequence[ParamSpec], apply: ApplyHook | None = None) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError("duplicate parameter names")
        self.specs = tuple(specs)
        self._index = {s.name: i for i, s in enumerate(self.specs)}
        self.values = {s.name: float(s.default) for s in self.specs}
        self._apply = apply

    def __len__(self) -> int:
        return len(self.specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def index(self, name: str) -> int:
        return self._index[name]

    def spec(self, name_or_index: str | int) -> ParamSpec | None:
        if isinstance(name_or_index, int):
            return self.specs[name_or_index] if 0 <= name_or_index < len(self.specs) else None
        i = self._index.get(name_or_index)
        return None if i is None else self.specs[i]

    def get(self, name: str) -> float:
        return self.values[name]

    def set(self, name: str, value: float) -> str:
        """Validate, apply, keep. '' on success, else why it was refused (the old value stays)."""
        spec = self.spec(name)
        if spec is None:
            return f"unknown parameter {name!r}"
        why = spec.check(value)
        if why:
            return why
        if self._apply is not None:
            why = self._apply(name, float(value))
            if why:
                return f"{name}: {why}"
        self.values[name] = float(value)
        return ""

    def load(self, values: dict[str, float]) -> None:
        """Initial values (e.g. from the parameter file), validated; ValueError names the bad one."""
        for name, value in values.items():
            spec = self.spec(name)
            if spec is None:
                raise ValueError(f"unknown parameter {name!r}")
            why = spec.check(float(value))
            if why:
                raise ValueError(why)
        self.values.update({k: float(v) for k, v in values.items()})

    def param_value(self, name: str) -> mav.MAVLink_param_value_message:
        i = self._index[name]
        spec = self.specs[i]
        return mav.MAVLink_param_value_message(
            name.encode("ascii"), float(self.values[name]), spec.param_type, len(self.specs), i
        )
