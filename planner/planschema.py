"""plan.json's schema: the types and shapes of its keys (pydantic, strict).

Only reading a plan needs it (`graspgait.planner.planfile.validate_schema` imports it when it runs), so
planning and writing a plan do not pay pydantic's import.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AllowInfNan, BaseModel, BeforeValidator, ConfigDict, Field, Strict

from graspgait.planner.status import STATUSES

_Num = Annotated[float, Strict(), AllowInfNan(False)]


def _integral(v: Any) -> Any:
    # JSON has one number type: 2.0 is the integer 2 (a bool or a string stays what it is and is refused)
    if isinstance(v, float) and v.is_integer():
        return int(v)
    return v


_Int = Annotated[int, BeforeValidator(_integral), Strict()]


class PlanSchema(BaseModel):
    """Types and shapes of plan.json's keys (pydantic, strict: no string or bool is taken for a number)."""

    model_config = ConfigDict(extra="allow", strict=True)

    format: str
    status: Literal[STATUSES]  # type: ignore[valid-type]
    message: str = ""
    task: dict[str, Any]
    modes: list[str]
    switch_times: list[_Num]
    t: Annotated[list[_Num], Field(min_length=2)]
    phase: list[_Int]
    state_names: list[str]
    x: list[list[_Num]]
    input_names: list[str]
    u: list[list[_Num]]
    u_interpolation: Literal["linear", "zoh"]
    contact_force_names: list[str]
    contact_force: list[list[_Num]]
    cost: _Num
    max_constraint_violation: Annotated[_Num, Field(ge=0)] | None = None
    solver: dict[str, Any]
    sensitivity: dict[str, _Num] = {}
    planner: dict[str, Any] = {}
    defect: dict[str, Any] = {}
