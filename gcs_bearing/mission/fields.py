"""The field types the mission's sections share, and the configuration of every section.

Every section is a frozen pydantic model that refuses unknown keys (:data:`STRICT`);
numbers are refused when not finite. Formulas (``protocol.bound``,
``simulation.nonlinearity``/``fault``) are parsed by :func:`expression_field` into
:class:`~gcs_bearing.mission.expressions.Expression` objects, validated with the field.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any

from pydantic import ConfigDict, Field

from gcs_bearing.mission.expressions import Expression

__all__ = [
    "STRICT",
    "Finite",
    "NonNegative",
    "Port",
    "Positive",
    "SysId",
    "expression_field",
]

#: The configuration of every section: unknown keys refused, frozen once validated.
STRICT = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Port = Annotated[int, Field(ge=1, le=65535)]
SysId = Annotated[int, Field(ge=1, le=255)]


def expression_field(names: tuple[str, ...]) -> Callable[[Any], Expression]:
    """A field's parser: an :class:`Expression` of ``names`` from a formula or a number."""

    def check(value: Any) -> Expression:
        if isinstance(value, Expression):
            return value
        return Expression.parse(value, names)

    return check
