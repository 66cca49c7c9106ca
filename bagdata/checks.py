"""Checks of config values at a command's boundary: each failure is one ``ValueError`` that names the
override key, the value given and what is expected (``num_samples='abc': expected an integer >= 1``).

    n = as_int(cfg.num_samples, "num_samples", lo=1)
    res = as_int(cfg.render.resolution, "render.resolution", lo=MIN_RESOLUTION, hi=MAX_RESOLUTION)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: Smallest and largest pixels per view the renderer is asked for. The cap is documented rather
#: than queried: the rig renders each view into a float RGBA target of resolution^2 pixels (16 bytes
#: each, 256 MiB at 4096), well inside every GL's GL_MAX_RENDERBUFFER_SIZE (>= 8192 on Mesa's
#: llvmpipe and desktop GPUs) and a 2x2 tile of 8192^2.
MIN_RESOLUTION = 8
MAX_RESOLUTION = 4096


def _range_text(lo, hi) -> str:
    if lo is not None and hi is not None:
        return f" in [{lo}, {hi}]"
    if lo is not None:
        return f" >= {lo}"
    if hi is not None:
        return f" <= {hi}"
    return ""


def as_int(value, key: str, lo: int | None = None, hi: int | None = None, none_ok: bool = False,
           hint: str = "") -> int | None:
    """``value`` as an int within ``[lo, hi]`` (None allowed if ``none_ok``), else ``ValueError`` naming ``key``."""
    if value is None and none_ok:
        return None
    expected = f"expected an integer{_range_text(lo, hi)}{' or null' if none_ok else ''}{hint}"
    if isinstance(value, bool):
        raise ValueError(f"{key}={value!r}: {expected}")
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, str):
        try:
            value = int(value.strip())
        except ValueError:
            raise ValueError(f"{key}={value!r}: {expected}") from None
    if not isinstance(value, int):
        raise ValueError(f"{key}={value!r}: {expected}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ValueError(f"{key}={value}: {expected}")
    return int(value)


def as_float(value, key: str, lo: float | None = None, hi: float | None = None, hi_open: bool = False,
             none_ok: bool = False) -> float | None:
    """``value`` as a finite float within ``[lo, hi]`` (``[lo, hi)`` if ``hi_open``), else ``ValueError`` naming ``key``."""
    if value is None and none_ok:
        return None
    rng = _range_text(lo, hi)
    if hi_open and rng.endswith("]"):
        rng = rng[:-1] + ")"
    expected = f"expected a number{rng}{' or null' if none_ok else ''}"
    if isinstance(value, bool):
        raise ValueError(f"{key}={value!r}: {expected}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{key}={value!r}: {expected}") from None
    if not math.isfinite(x) or (lo is not None and x < lo) or (hi is not None and (x >= hi if hi_open else x > hi)):
        raise ValueError(f"{key}={value}: {expected}")
    return x


def as_bool(value, key: str) -> bool:
    """``value`` as a bool (true/false), else ``ValueError`` naming ``key``."""
    if isinstance(value, bool):
        return value
    raise ValueError(f"{key}={value!r}: expected true or false")


def one_of(value, key: str, choices: Sequence[str]) -> str:
    """``value`` if it is one of ``choices``, else ``ValueError`` naming ``key``."""
    if value not in choices:
        raise ValueError(f"{key}={value!r}: expected one of {', '.join(map(str, choices))}")
    return value


def as_resolution(value, key: str, none_ok: bool = False) -> int | None:
    """Pixels per view in ``[MIN_RESOLUTION, MAX_RESOLUTION]`` (the renderer's documented range)."""
    return as_int(value, key, lo=MIN_RESOLUTION, hi=MAX_RESOLUTION, none_ok=none_ok,
                  hint=" (pixels per view; the cap keeps the render targets inside what GL allocates)")
