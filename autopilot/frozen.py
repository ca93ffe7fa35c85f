"""A quicker ``__init__`` for the frozen, slotted dataclasses the pair builds at every step.

``@dataclass(frozen=True)`` writes an ``__init__`` that stores each field with
``object.__setattr__(self, "name", value)``: the generic attribute path, which looks the name up
along the class's MRO to find the slot's descriptor before it stores. ``slot_init`` replaces it
by one with the same signature and defaults that calls each slot's descriptor directly
(quicker: ``python bench/frozen_init.py`` prints by how much). The class stays what it was:
frozen (assigning a field raises ``FrozenInstanceError``), with the same fields, equality,
hash, ``repr``, ``dataclasses.replace`` and pickling.

Applied to the values made every step: the plant's ``PlantState`` (two a step), the
controller's ``VehicleState``, ``PositionSetpoint`` and the cascade stages' outputs, the
ground station's ``Target`` and the sensor samples (``autopilot.estimation.samples``).
"""

from __future__ import annotations

import dataclasses
import types


def slot_init(cls: type) -> type:
    """Give ``cls``, a ``@dataclass(frozen=True, slots=True)`` class, the quicker ``__init__``
    (see the module doc); return ``cls``. TypeError for any other class, and for fields this
    ``__init__`` would get wrong: ``init=False``, keyword-only, a ``default_factory``, an
    ``InitVar`` or ``ClassVar``, or a ``__post_init__``."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise TypeError(f"slot_init: {cls.__name__} is not a frozen dataclass with slots")
    fields = dataclasses.fields(cls)
    if hasattr(cls, "__post_init__") or len(fields) != len(cls.__dataclass_fields__):
        raise TypeError(f"slot_init: {cls.__name__} has a __post_init__, an InitVar or a "
                        "ClassVar")
    names: dict[str, object] = {}
    params_src, body = [], []
    for i, f in enumerate(fields):
        if not f.init or f.kw_only or f.default_factory is not dataclasses.MISSING:
            raise TypeError(f"slot_init: {cls.__name__}.{f.name} is not a plain field "
                            "(init=False, keyword-only or a default_factory)")
        slot = cls.__dict__.get(f.name)
        if not isinstance(slot, types.MemberDescriptorType):
            raise TypeError(f"slot_init: {cls.__name__}.{f.name} is not a slot")
        names[f"_set_{i}"] = slot.__set__
        if f.default is dataclasses.MISSING:
            params_src.append(f.name)
        else:
            names[f"_default_{i}"] = f.default
            params_src.append(f"{f.name}=_default_{i}")
        body.append(f"    _set_{i}(self, {f.name})")
    source = (f"def __init__(self, {', '.join(params_src)}):\n" + "\n".join(body or ["    pass"])
              + "\n")
    exec(source, names)  # noqa: S102 - the dataclass module's own way of writing __init__
    init = names["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__module__ = cls.__module__
    init.__doc__ = cls.__init__.__doc__
    init.__annotations__ = dict(cls.__init__.__annotations__)  # the signature, types included
    cls.__init__ = init
    return cls


__all__ = ["slot_init"]
