"""The shared vocabulary of validated settings: a strict pydantic base and constrained numbers.

Every config and checkpoint schema (scenes, training, search, model
checkpoints) builds on :class:`Strict`: unknown fields are errors (they are
usually typos) and values are frozen once read.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

#: A finite float.
Finite = Annotated[float, Field(allow_inf_nan=False)]
#: A finite float > 0.
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
#: A finite float >= 0.
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
#: A fraction in (0, 1].
Fraction = Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]


class Strict(BaseModel):
    """Base model: unknown fields are errors, and values are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True)
