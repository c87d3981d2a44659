"""The number checks of the core's settings, each failing as one :class:`~.errors.ConfigError` line."""

from __future__ import annotations

import math
from typing import Any

from .errors import ConfigError

__all__ = ["finite_positive", "non_negative", "require"]


def require(cond: bool, key: str, problem: str, err: type[ConfigError] = ConfigError) -> None:
    """Raise ``err(key, problem)`` unless ``cond``."""
    if not cond:
        raise err(key, problem)


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value)


def finite_positive(value: Any, key: str, *, allow_zero: bool = False, err: type[ConfigError] = ConfigError) -> None:
    """``value`` is a finite number > 0 (``allow_zero``: >= 0)."""
    ok = _number(value) and math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    require(ok, key, f"must be a {'non-negative' if allow_zero else 'positive'} finite number, got {value!r}", err)


def non_negative(value: Any, key: str, *, err: type[ConfigError] = ConfigError) -> None:
    """``value`` is a number >= 0, ``inf`` included (a tolerance: inf switches its check off)."""
    require(_number(value) and value >= 0, key, f"must be a number >= 0 (inf: no check), got {value!r}", err)
