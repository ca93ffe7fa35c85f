"""``autopilot.frozen.slot_init``: the quicker ``__init__`` makes the same frozen value as the one
``@dataclass(frozen=True, slots=True)`` writes, and refuses the classes it would get wrong."""

from __future__ import annotations

import copy
import dataclasses
import inspect
import pickle
from dataclasses import dataclass, field
from typing import ClassVar

import pytest

from autopilot.control.attitude_smc import AttitudeSMCOutput
from autopilot.control.position_smc import PositionSMCOutput
from autopilot.control.types import AttitudeReference, PositionSetpoint, VehicleState
from autopilot.estimation import samples
from autopilot.frozen import slot_init
from autopilot.targets import Target
from sitl_plant.dynamics import PlantState

DECORATED = (VehicleState, PositionSetpoint, AttitudeReference, AttitudeSMCOutput,
             PositionSMCOutput, Target, PlantState, samples.ImuSample, samples.MagSample,
             samples.BaroSample, samples.GpsSample, samples.MocapSample, samples.SensorFrame)


def _twin(cls):
    """``cls`` as the dataclass decorator alone makes it (the generated ``__init__``)."""
    namespace = {f.name: f.default for f in dataclasses.fields(cls)
                 if f.default is not dataclasses.MISSING}
    namespace["__annotations__"] = {f.name: f.type for f in dataclasses.fields(cls)}
    return dataclass(frozen=True, slots=True)(type(cls.__name__, (), namespace))


def _values(cls, salt: float):
    """Distinct arguments for every field of ``cls`` (tuples of floats, floats, a bool)."""
    out = []
    for i, f in enumerate(dataclasses.fields(cls)):
        if isinstance(f.default, bool):
            out.append(i % 2 == 0)
        elif isinstance(f.default, float) or f.type in ("float", float):
            out.append(salt + i)
        else:
            out.append(tuple(salt + i + k / 10.0 for k in range(3)))
    return out


@pytest.mark.parametrize("cls", DECORATED, ids=lambda c: c.__name__)
def test_a_decorated_value_is_the_dataclass_value(cls):
    """Same signature (names, order, defaults), same fields from positional, keyword and
    default arguments, still frozen, equal and hashed alike, pickled and replaced alike."""
    twin = _twin(cls)
    assert inspect.signature(cls.__init__) == inspect.signature(twin.__init__)
    assert cls.__init__ is not twin.__init__ and cls.__init__.__qualname__.startswith(
        cls.__qualname__)
    names = [f.name for f in dataclasses.fields(cls)]
    args = _values(cls, 1.5)
    made = (cls(*args), cls(**dict(zip(names, args))))
    expected = twin(*args)
    for value in made:
        assert [getattr(value, n) for n in names] == [getattr(expected, n) for n in names]
        assert all(getattr(value, n) is a for n, a in zip(names, args))  # stored as given
        assert value == made[0] and hash(value) == hash(made[0])
        assert repr(value).split("(", 1)[1] == repr(expected).split("(", 1)[1]
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(value, names[0], None)
        assert pickle.loads(pickle.dumps(value)) == value and copy.copy(value) == value
    required = [f for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING]
    shortest = cls(*args[:len(required)])
    for f in dataclasses.fields(cls)[len(required):]:
        assert getattr(shortest, f.name) == f.default
    changed = dataclasses.replace(made[0], **{names[-1]: args[0]})
    assert getattr(changed, names[-1]) is args[0] and type(changed) is cls
    with pytest.raises(TypeError):
        cls(*args, "one too many")


def test_slot_init_refuses_what_it_would_get_wrong():
    """Not a frozen slotted dataclass, or fields its ``__init__`` would not handle: TypeError,
    the class left as it was."""
    @dataclass(frozen=True)
    class NoSlots:
        x: float = 0.0

    @dataclass(slots=True)
    class NotFrozen:
        x: float = 0.0

    @dataclass(frozen=True, slots=True)
    class Factory:
        x: list = field(default_factory=list)

    @dataclass(frozen=True, slots=True)
    class KwOnly:
        x: float = field(default=0.0, kw_only=True)

    @dataclass(frozen=True, slots=True)
    class NotInit:
        x: float = field(default=0.0, init=False)

    @dataclass(frozen=True, slots=True)
    class PostInit:
        x: float = 0.0

        def __post_init__(self):
            pass

    @dataclass(frozen=True, slots=True)
    class WithClassVar:
        x: float = 0.0
        unit: ClassVar[str] = "m"

    for cls in (NoSlots, NotFrozen, Factory, KwOnly, NotInit, PostInit, WithClassVar, tuple):
        before = cls.__init__
        with pytest.raises(TypeError, match="slot_init"):
            slot_init(cls)
        assert cls.__init__ is before, cls
