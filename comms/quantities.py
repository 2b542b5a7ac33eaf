"""Constrained numbers for configuration records: the checks a field's type can carry.

A record built from a user's config (msgspec.convert: TOML, --set) is checked against
these before it exists; sim.config turns a failed check into one line that names the
key, the bound and the value given. Relations between fields are checked by the
records themselves (__post_init__).
"""

from __future__ import annotations

from typing import Annotated

import msgspec

Probability = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
Positive = Annotated[float, msgspec.Meta(gt=0.0)]
PositiveInt = Annotated[int, msgspec.Meta(ge=1)]
NonNegativeInt = Annotated[int, msgspec.Meta(ge=0)]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]  # a share or a degree in [0, 1]
