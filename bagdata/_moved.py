"""Old import paths of modules that moved (issue #28's house move), kept for one release.

Each old module is a two-line file calling :func:`moved`: the first import warns once with a
``DeprecationWarning`` naming the new path, and the old name then *is* the new module (one module
object, so classes and ``isinstance`` agree whichever path imported them).
"""

from __future__ import annotations

import importlib
import sys
import warnings


def moved(old: str, new: str, *, package: bool = False) -> None:
    """Make module ``old`` an alias of ``new`` (a package alias keeps its own ``__path__`` so that its
    submodules' alias files are found; its names are copied from ``new``)."""
    warnings.warn(f"{old} moved to {new}; the old path goes in the next release", DeprecationWarning, stacklevel=3)
    target = importlib.import_module(new)
    if package:
        names = getattr(target, "__all__", [n for n in vars(target) if not n.startswith("_")])
        vars(sys.modules[old]).update({n: getattr(target, n) for n in names})
    else:
        sys.modules[old] = target
