"""Type tests the frozen config dataclasses validate their fields with.

``bool`` is a subclass of ``int`` in Python; a config field that wants a count or a number must
still refuse ``True``/``False``, so both tests exclude it.
"""

from __future__ import annotations

import math
from typing import Any


def is_int(value: Any) -> bool:
    """An ``int`` that is not a ``bool``."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_finite_number(value: Any) -> bool:
    """A finite ``int`` or ``float`` that is not a ``bool``."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
