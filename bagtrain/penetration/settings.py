"""The settings groups of :class:`~bagtrain.penetration.resolver.PenetrationResolver` (lengths in
metres), each a frozen dataclass that ``conf/penetration/default.yaml`` builds by ``_target_`` under
``resolver.<group>``; the resolver also takes a plain mapping of the same keys.

Groups: ``drive`` (the proxy solve and how it drives the visual mesh), ``projection`` (the final
surface projection and its untangling), ``outward`` (the smoothed outward directions), ``relax``
(the taut pass), ``lift`` (the whole-layer lift) and ``inner_yield`` (the solved layers pressed in
under a new one), ``sampling`` (the surface samples of the solver and the report).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import TypeVar

#: the moves the final surface projection may try (:class:`ProjectionSettings`)
PROJECTION_FIELDS = ("gaussian", "smooth", "outward")


def _set(obj, **values) -> None:
    """Normalise the fields of a frozen dataclass ``obj`` in its ``__post_init__``."""
    for name, value in values.items():
        object.__setattr__(obj, name, value)


def _at_least_zero(group: str, **values) -> None:
    for name, value in values.items():
        if value < 0:
            raise ValueError(f"{group}.{name} must be >= 0, got {value}")


def _positive(group: str, **values) -> None:
    for name, value in values.items():
        if not value > 0:
            raise ValueError(f"{group}.{name} must be > 0, got {value}")


@dataclass(frozen=True)
class DriveSettings:
    """The proxy solve and the visual mesh it drives.

    rounds: extra proxy solves when the driven visual mesh still has vertices inside: the proxy
        vertices driving them get that much more margin, and the proxy is solved again.
    refine: after driving the visual mesh, run the solver once more on the visual mesh itself (its
        driven state as rest) for what the proxy missed: parts hidden from every camera, features
        finer than the proxy. Vertices with nothing to fix do not move.
    smooth: metres; > 0 smooths the displacement carried from the proxy to the visual mesh over
        about that length (:func:`~bagtrain.penetration.smooth.smooth_field`; the solved layers
        pressed in under a new one too), vertices closer than ``couple`` linked, so the two sides of
        a thin thick-shell part (a hat brim) move as one.
    """

    rounds: int = 2
    refine: bool = False
    smooth: float = 0.01
    couple: float = 0.008

    def __post_init__(self) -> None:
        _set(self, rounds=int(self.rounds), refine=bool(self.refine), smooth=float(self.smooth),
             couple=float(self.couple))
        _at_least_zero("drive", rounds=self.rounds, smooth=self.smooth, couple=self.couple)


@dataclass(frozen=True)
class ProjectionSettings:
    """The final surface projection (:mod:`~bagtrain.penetration.search`) of what the surface
    constraint still finds, and the untangling after it.

    fields: the moves of the vertices' neighbours, tried in turn (:data:`PROJECTION_FIELDS`):
        ``outward`` (a height field along the smoothed outward directions, :class:`OutwardSettings`),
        ``gaussian`` (neighbours within ``radius`` follow by a Gaussian share) and/or ``smooth`` (a
        screened harmonic field fading over ``radius``,
        :func:`~bagtrain.penetration.smooth.smooth_displacement`, so a coarse thick shell bends
        rather than folds).
    radius: metres; neighbours of a fixed vertex within it move too, so close visual layers do not
        cross (0: the vertex alone). couple: metres, vertices closer than that move together in the
        smooth field even where the mesh does not link them.
    rounds: passes at most; a projection stops as soon as the surface constraint holds.
    untangle_rounds: rounds that undo the self-intersections the solve created (0: none;
        :mod:`~bagtrain.penetration.untangle`).
    """

    fields: tuple[str, ...] = PROJECTION_FIELDS
    radius: float = 0.02
    couple: float = 0.0
    rounds: int = 12
    untangle_rounds: int = 8

    def __post_init__(self) -> None:
        _set(self, fields=tuple(self.fields), radius=float(self.radius), couple=float(self.couple),
             rounds=int(self.rounds), untangle_rounds=int(self.untangle_rounds))
        if not self.fields or any(m not in PROJECTION_FIELDS for m in self.fields):
            raise ValueError(f"projection.fields must be a non-empty list of {' / '.join(PROJECTION_FIELDS)}, "
                             f"got {self.fields}")
        _at_least_zero("projection", radius=self.radius, couple=self.couple, untangle_rounds=self.untangle_rounds)
        _positive("projection", rounds=self.rounds)


@dataclass(frozen=True)
class OutwardSettings:
    """What "outside" means to the surface constraint, and the ``outward`` projection field.

    radius: metres; > 0: the body normals smoothed over this radius
        (:class:`~bagtrain.penetration.surface_probe.OutwardField`), so a fringe lying across the
        nose and the eye sockets moves forward, off the face, not sideways off the nose's flank (0:
        the body normal at the vertices; the ``outward`` field needs > 0).
    cloth_radius: metres; those directions are then smoothed over the layer itself (a strand whose
        tip hangs into the mouth takes the direction of the strand on the face).
    slope: the ``outward`` field raises the vertices that ask by what they ask; the others follow a
        screened harmonic field fading over ``slope`` times the highest raise (at least
        ``projection.radius``), so a strand lifted 15 mm off the nose bends over about 45 mm
        instead of folding (edges stretch by about ``1 / (2 slope^2)`` at most).
    """

    radius: float = 0.03
    cloth_radius: float = 0.06
    slope: float = 3.0

    def __post_init__(self) -> None:
        _set(self, radius=float(self.radius), cloth_radius=float(self.cloth_radius), slope=float(self.slope))
        _at_least_zero("outward", radius=self.radius, cloth_radius=self.cloth_radius, slope=self.slope)


@dataclass(frozen=True)
class RelaxSettings:
    """The taut pass (:func:`~bagtrain.penetration.relax.relax_stretch`) of a cleared layer that grew.

    iterations: passes shortening the edges the solve stretched back towards their input length,
        the vertices it did not move held (0: never).
    min_area_change: a cleared layer is pulled taut when its area changed by more than this
        (relative); the taut state is kept when it is clear, changed the area less and crosses
        itself no more.
    push_every: what the passes sink is pushed out every this many passes, then until nothing does.
    """

    iterations: int = 80
    min_area_change: float = 0.01
    push_every: int = 4

    def __post_init__(self) -> None:
        _set(self, iterations=int(self.iterations), min_area_change=float(self.min_area_change),
             push_every=int(self.push_every))
        _at_least_zero("relax", iterations=self.iterations, min_area_change=self.min_area_change)
        _positive("relax", push_every=self.push_every)


@dataclass(frozen=True)
class LiftSettings:
    """A layer over solved layers first moved as a whole, as cloth resting on them is (a hat rises
    on the hair instead of inflating; :func:`~bagtrain.penetration.lift_press.lift_layer`).

    max_distance: metres the translation may reach (0: never).
    gain: the translation is kept when it removes at least this share of the area-weighted push needed.
    stop: it follows the mean push of the vertices under the layers below until this share is gone
        (the solve deforms the cloth for the rest); ``0 < gain <= stop <= 1``.
    coherence: it is tried only where the pushes agree, the push-weighted mean of their body
        normals at least this long (1: all one way; a hat pushed up off hair about 0.45, a suit
        pushed out all round off tights under 0.2: no translation clears a layer wrapped round the body).
    """

    max_distance: float = 0.05
    gain: float = 0.5
    stop: float = 0.9
    coherence: float = 0.3

    def __post_init__(self) -> None:
        _set(self, max_distance=float(self.max_distance), gain=float(self.gain), stop=float(self.stop),
             coherence=float(self.coherence))
        _at_least_zero("lift", max_distance=self.max_distance)
        if not 0 < self.gain <= self.stop <= 1:
            raise ValueError(f"need 0 < lift.gain <= lift.stop <= 1, got {self.gain}, {self.stop}")
        if not 0 <= self.coherence <= 1:
            raise ValueError(f"lift.coherence must be in [0, 1], got {self.coherence}")


@dataclass(frozen=True)
class InnerYieldSettings:
    """The solved layers under a new layer pressed in where they stick out of it, as tights under a
    suit are (:func:`~bagtrain.penetration.lift_press.press_inner`).

    depth: metres; > 0: they are pressed to this much under the new layer (where they stick out of
        it or lie less than this below it), no closer to the body than twice the visual margin; a
        pressed layer is checked again against the body, its own inner layers and its
        self-crossings, what sank too far pushed back out, and pressed less where that fails (0:
        inner layers never move again).
    share: the pressed layer's area may change by at most this share of ``max_area_change``, in (0, 1].
    """

    depth: float = 0.002
    share: float = 0.7

    def __post_init__(self) -> None:
        _set(self, depth=float(self.depth), share=float(self.share))
        _at_least_zero("inner_yield", depth=self.depth)
        if not 0 < self.share <= 1:
            raise ValueError(f"inner_yield.share must be in (0, 1], got {self.share}")


@dataclass(frozen=True)
class SamplingSettings:
    """Surface samples (area-weighted, at least ``min_per_face`` on every triangle).

    per_m2: the solver's (its surface constraint, seed ``seed``). report_per_m2: the report's
    (seeds ``seed + 1`` before, ``seed + 2`` after) and the verification's (``seed + 3``).
    """

    per_m2: float = 40000.0
    min_per_face: int = 4
    report_per_m2: float = 100000.0
    seed: int = 0

    def __post_init__(self) -> None:
        _set(self, per_m2=float(self.per_m2), min_per_face=int(self.min_per_face),
             report_per_m2=float(self.report_per_m2), seed=int(self.seed))
        _positive("sampling", per_m2=self.per_m2, min_per_face=self.min_per_face, report_per_m2=self.report_per_m2)


S = TypeVar("S")


def as_settings(cls: type[S], value: S | Mapping, key: str) -> S:
    """``value`` as the settings dataclass ``cls``: itself, or built from a mapping of its keys
    (a Hydra node without ``_target_``); ``key`` names the group in errors."""
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise ValueError(f"{key}: unknown keys {unknown}; the keys are {sorted(known)}")
        return cls(**value)
    raise ValueError(f"{key} must be a {cls.__name__} or a mapping of its keys, got {type(value).__name__}")
