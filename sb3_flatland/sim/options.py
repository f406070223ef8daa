"""The simulator's options as one value: built and checked once, written into every record name, passed whole.

A record's ``controller`` column names the options it ran under after an ``@`` when they are not the defaults
(``conflict_aware@shield``, ``pp_decisions@decision_points``, ``maze@single_signals,shield``), so that rows of the
same controller under other options never mix in a table.
"""

from __future__ import annotations

from dataclasses import dataclass

from sb3_flatland.errors import UnknownNameError
from sb3_flatland.sim.decision_sets import DECISION_SETS, DEFAULT_DECISION_SET, check_decision_set

#: The token of the shield in a record name's options.
SHIELD_TOKEN = "shield"


@dataclass(frozen=True)
class SimOptions:
    """What a :class:`~sb3_flatland.sim.simulator.Simulator` is built with, besides its env.

    :param decision_set: where on-map trains are asked (a name of
        :data:`~sb3_flatland.sim.decision_sets.DECISION_SETS`).
    :param shield: mask moves onto track an oncoming train will use (:mod:`sb3_flatland.sim.shield`).
    :raises UnknownNameError: for an unknown decision set.
    :raises TypeError: for a shield that is not a bool.
    """

    decision_set: str = DEFAULT_DECISION_SET
    shield: bool = False

    def __post_init__(self) -> None:
        check_decision_set(self.decision_set)
        if not isinstance(self.shield, bool):
            raise TypeError(f"shield={self.shield!r} must be True or False")

    @property
    def suffix(self) -> str:
        """``@TOKENS`` for a record name (empty for the defaults)."""
        tokens = [self.decision_set] if self.decision_set != DEFAULT_DECISION_SET else []
        if self.shield:
            tokens.append(SHIELD_TOKEN)
        return "@" + ",".join(tokens) if tokens else ""

    def name(self, spec: str) -> str:
        """The record name of controller ``spec`` under these options."""
        return spec + self.suffix

    @classmethod
    def of(cls, options: "SimOptions | dict | None") -> "SimOptions":
        """Options from options, a dict of their fields (a config's), or None (the defaults).

        :raises UnknownNameError: for an unknown decision set; :raises TypeError: for an unknown field or a bad shield.
        """
        if options is None:
            return cls()
        if isinstance(options, cls):
            return options
        if isinstance(options, dict):
            return cls(**options)
        raise TypeError(f"simulator options must be SimOptions or a dict, not {type(options).__name__}")

    def as_dict(self) -> dict:
        """The fields, for a run's config, a record or a shard's meta."""
        return {"decision_set": self.decision_set, "shield": self.shield}

    @classmethod
    def split(cls, name: str) -> tuple[str, "SimOptions"]:
        """``(spec, options)`` of a record name (the inverse of :meth:`name`); a name whose ``@`` tail is not made of
        option tokens is all spec."""
        spec, sep, tail = name.rpartition("@")
        tokens = tail.split(",") if sep else []
        if not tokens or any(t not in DECISION_SETS and t != SHIELD_TOKEN for t in tokens):
            return name, cls()
        sets = [t for t in tokens if t in DECISION_SETS]
        if len(sets) > 1:
            raise UnknownNameError(f"record name {name!r} names two decision sets")
        return spec, cls(sets[0] if sets else DEFAULT_DECISION_SET, SHIELD_TOKEN in tokens)


#: The default options: the ``signals`` decision set, no shield.
DEFAULT_OPTIONS = SimOptions()
