"""The shared vocabulary of validated settings: a strict pydantic base and constrained numbers.

Every config and checkpoint schema (scenes, training, search, model
checkpoints) builds on :class:`Strict`: unknown fields are errors (they are
usually typos) and values are frozen once read. Numbers and switches are
strict: a string is never read as a number (``"0.1"``), a boolean never as a
number (``true`` as a coordinate) and a float never as an integer; an
integer is a valid float.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

#: A finite float.
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
#: A finite float > 0.
Positive = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]
#: A finite float >= 0.
NonNegative = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]
#: A fraction in (0, 1].
Fraction = Annotated[float, Field(strict=True, gt=0, le=1, allow_inf_nan=False)]
#: An integer (bounds are added where it is used: ``Annotated[Integer, Field(ge=1)]``).
Integer = Annotated[int, Field(strict=True)]
#: A random seed: what numpy and torch accept.
Seed = Annotated[int, Field(strict=True, ge=0, lt=2**63)]
#: A switch: ``true`` or ``false`` only.
Switch = Annotated[bool, Field(strict=True)]


class Strict(BaseModel):
    """Base model: unknown fields are errors, and values are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True)
