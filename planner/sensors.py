"""Sensor placement on the mechanism and the beam-cone measurement models (§3.2, §4.2).

Sensor model (§3.2)
-------------------
A sensor is rigidly attached to the backbone at arc length ``s``; its measurement axis is
the right-hand normal n = (cos θ, −sin θ) (side +1), −n (side −1) or the tangent
u = (sin θ, cos θ) (``side='front'``), optionally turned by a fixed ``mount_angle``
(clockwise, like θ). The sensor sees the *nearest obstacle point inside its beam cone*
(apex at the sensor, axis the measurement axis) — not the obstacle point nearest to the
backbone — and, unable to resolve the angle, reports that distance as if it lay on the
centre line. The cone query itself is :meth:`planner.world.PlacedWorld.cone_query`.

Ultrasonic (§4.2)
-----------------
* Cone: "about twenty degrees of conical ambiguity" is read as the *full* apex angle,
  i.e. a half-angle of 10°.
* Calibrated range 0.10–2.5 m. Beyond ``max_range`` (or nothing in the cone): **no echo**,
  reported as ``distance = inf`` and ``detected = False``.
* Inside the blind zone (nearest point closer than ``min_range``): the sensor reports
  ``distance = min_range`` exactly (no noise) with ``too_close = True`` and
  ``detected = True`` — an echo that came back before the receiver could time it.
* "2% accuracy" is read as a 1-sigma relative error: the reading is
  d · (1 + accuracy · z), z ~ N(0, 1), ``accuracy = 0.02``. It is not clipped to the
  calibrated range.

Infrared (§4.2)
---------------
* Binary presence of an obstacle point in the cone within the adjustable ``threshold``
  (default 4 in = 0.1016 m; ``max_range`` holds it).
* Cone: "narrower" than the ultrasonic one; assumed full angle 15° (half-angle 7.5°).
* Optional false-negative rate (a present obstacle is missed with that probability) and
  false-positive rate (an empty cone reports presence with that probability).

Randomness comes only from a ``numpy.random.Generator`` passed in. Every sweep draws one
standard normal and one uniform per sensor, in sensor order, whatever the world holds,
so a seeded run is reproducible and independent of obstacle layout.

Layouts
-------
* ``"testbed"`` (the default): the paper's 20 IR + 11 US (§4.2, Fig. 10) — see
  :func:`testbed_layout` for ids and stations.
* ``"skin"``: a dense proximity skin, the "massively redundant sensor arrays" the paper
  leaves to future work — IR sensors on both sides at evenly spaced stations along the
  whole arm (default 150 per side, 300 in all), with the paper's 11 sonars kept for the
  FSM — see :func:`skin_layout`. More than 256 sensors need more than one sensor bus
  (§4.1: 256 addresses per bus); the emulated testbed spreads them over several.

Two sensors of one kind looking the same way (side and mount angle) closer together along
the arm than :data:`MIN_SENSOR_PITCH` would sit on top of each other: :func:`check_overlap`
refuses such a layout.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from planner._checks import count, finite_array, non_negative, positive
from planner.backbone import Backbone
from planner.world import PlacedWorld

INCH = 0.0254
"""One inch in metres."""

IR_THRESHOLD = 4.0 * INCH
"""Default IR detection threshold: four inches (m), §4.2."""

MAX_SENSORS = 256
"""Sensors the CPU can address on the sensor bus (8-bit data path), §4.1."""

KINDS = ("ir", "us")

LAYOUTS = ("testbed", "skin")
"""The named sensor layouts (see the module docstring)."""

SKIN_PER_SIDE = 150
"""IR stations per side of the default skin (300 IR in all)."""

MIN_SENSOR_PITCH = 0.005
"""Closest two sensors of one kind, side and mount angle may sit along the arm (m; assumed:
the footprint of one sensor board's emitter and receiver)."""


@dataclass(frozen=True)
class SensorSpec:
    """One sensor: where it sits, where it looks, and its measurement model.

    Attributes
    ----------
    id : int
        Stable identifier (>= 0), unique in a layout.
    name : str
        Human-readable name, e.g. ``"ir-3R"``.
    kind : str
        ``"ir"`` (binary proximity) or ``"us"`` (ultrasonic range).
    s : float
        Arc length of the attachment point on the backbone (m), in [0, L].
    side : int or str
        +1: looks along +n (right of the direction of travel), −1: along −n,
        ``"front"``: along the tangent u.
    half_angle : float
        Beam-cone half-angle (rad), in [0, π/2).
    min_range : float
        Near limit (m), >= 0: the ultrasonic blind zone (0 for IR).
    max_range : float
        Far limit (m), > min_range: the ultrasonic calibrated range, the IR threshold.
    accuracy : float
        Ultrasonic 1-sigma relative range error (dimensionless), >= 0.
    false_positive : float
        IR probability of reporting presence with nothing in range, in [0, 1].
    false_negative : float
        IR probability of missing an obstacle in range, in [0, 1].
    mount_angle : float
        Fixed rotation of the measurement axis from its nominal direction (rad,
        clockwise like θ).
    """

    id: int
    name: str
    kind: str
    s: float
    side: int | str
    half_angle: float
    min_range: float
    max_range: float
    accuracy: float = 0.0
    false_positive: float = 0.0
    false_negative: float = 0.0
    mount_angle: float = 0.0

    def __post_init__(self):
        if isinstance(self.id, bool) or not isinstance(self.id, int | np.integer) or self.id < 0:
            raise ValueError(f"Expected sensor `id` to be an integer >= 0, got {self.id!r}")
        object.__setattr__(self, "id", int(self.id))
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Expected sensor {self.id} `name` to be a non-empty string")
        if self.kind not in KINDS:
            raise ValueError(f"Expected sensor {self.id} `kind` in {KINDS}, got {self.kind!r}")
        if self.side not in (1, -1, "front") or isinstance(self.side, bool):
            raise ValueError(
                f"Expected sensor {self.id} `side` to be +1, -1 or 'front', got {self.side!r}"
            )
        tag = f"sensor {self.id} "
        object.__setattr__(self, "s", non_negative(tag + "s", self.s))
        ha = non_negative(tag + "half_angle", self.half_angle)
        if ha >= 0.5 * math.pi:
            raise ValueError(f"Expected `{tag}half_angle` < π/2 rad, got {self.half_angle!r}")
        object.__setattr__(self, "half_angle", ha)
        lo = non_negative(tag + "min_range", self.min_range)
        hi = positive(tag + "max_range", self.max_range)
        if hi <= lo:
            raise ValueError(
                f"Expected `{tag}max_range` > min_range = {lo:g} m, got {self.max_range!r}"
            )
        object.__setattr__(self, "min_range", lo)
        object.__setattr__(self, "max_range", hi)
        object.__setattr__(self, "accuracy", non_negative(tag + "accuracy", self.accuracy))
        for field in ("false_positive", "false_negative"):
            p = non_negative(tag + field, getattr(self, field))
            if p > 1.0:
                raise ValueError(f"Expected `{tag}{field}` in [0, 1], got {p!r}")
            object.__setattr__(self, field, p)
        mount = finite_array(tag + "mount_angle", self.mount_angle, ())
        object.__setattr__(self, "mount_angle", float(mount))

    # -- named constructors ------------------------------------------------------------
    @classmethod
    def ultrasonic(
        cls,
        id: int,
        s: float,
        side: int | str,
        *,
        name: str | None = None,
        half_angle: float = math.radians(10.0),
        min_range: float = 0.10,
        max_range: float = 2.5,
        accuracy: float = 0.02,
        mount_angle: float = 0.0,
    ) -> SensorSpec:
        """An ultrasonic range sensor with the paper's figures (§4.2) as defaults.

        Defaults: 10° half-angle (20° cone), 0.10–2.5 m, 2% (1-sigma) accuracy.
        """
        return cls(
            id, name or f"us-{id}", "us", s, side, half_angle, min_range, max_range,
            accuracy=accuracy, mount_angle=mount_angle,
        )  # fmt: skip

    @classmethod
    def infrared(
        cls,
        id: int,
        s: float,
        side: int | str,
        *,
        name: str | None = None,
        threshold: float = IR_THRESHOLD,
        half_angle: float = math.radians(7.5),
        false_positive: float = 0.0,
        false_negative: float = 0.0,
        mount_angle: float = 0.0,
    ) -> SensorSpec:
        """An infrared proximity sensor (§4.2): presence within ``threshold`` (m).

        Defaults: threshold 4 in = 0.1016 m, 7.5° half-angle (assumed), no false readings.
        """
        return cls(
            id, name or f"ir-{id}", "ir", s, side, half_angle, 0.0, threshold,
            false_positive=false_positive, false_negative=false_negative,
            mount_angle=mount_angle,
        )  # fmt: skip

    @property
    def threshold(self) -> float | None:
        """IR detection threshold (m) (= ``max_range``); None for ultrasonic sensors."""
        return self.max_range if self.kind == "ir" else None

    def with_threshold(self, threshold: float) -> SensorSpec:
        """This IR sensor with another detection threshold (m), as set by its potentiometer."""
        if self.kind != "ir":
            raise ValueError(f"Expected an IR sensor for `with_threshold`, got sensor {self.id}")
        return replace(self, max_range=positive("threshold", threshold))


# -- the testbed layout -------------------------------------------------------------------


def testbed_layout(
    L: float = 4.88, n_bays: int = 10, extra_ir: bool = False
) -> tuple[SensorSpec, ...]:
    """The sensors of the paper's testbed (§4.2, Fig. 10), with default models.

    Bays are numbered i = 0 … n_bays − 1 from the base; bay i spans
    [i, i + 1] · L / n_bays. "R" is side +1 (along +n), "L" side −1.

    * IR (ids 0 … 2·n_bays − 1): two per bay at the mid-station
      s = (i + 0.5) · L / n_bays, facing outward: id 2i on side +1, 2i + 1 on side −1.
    * Ultrasonic pairs on alternate bays — the odd bays 1, 3, 5, 7, 9 — at their
      mid-stations, facing outward (ids continue: +1 then −1 per bay), then one at the
      front, s = L, facing along the end tangent.
    * ``extra_ir``: the planned 24 more IR. Two more per bay at the bay's proximal station
      s = i · L / n_bays (sides +1, −1), so that with the standard ones each side carries
      an IR every L / (2 n_bays); and four at the front (s = L) looking forward, fanned at
      mount angles −22.5°, −7.5°, +7.5°, +22.5°, so their 15° cones tile ±30°.

    For the default 10 bays: IR 0–19, US 20–30 (30 = front), extra IR 31–54
    (31–50 on the bays, 51–54 at the front).

    Parameters
    ----------
    L : float
        Backbone length (m), default 4.88 (≈16 ft, §5).
    n_bays : int
        Number of bays, default 10.
    extra_ir : bool
        Include the 24 additional IR sensors.

    Returns
    -------
    tuple[SensorSpec, ...]
        Validated with :func:`validate_layout`.
    """
    L = positive("L", L)
    n_bays = count("n_bays", n_bays, 1)
    bay = L / n_bays
    specs: list[SensorSpec] = []
    sides = ((1, "R"), (-1, "L"))
    for i in range(n_bays):
        for side, tag in sides:
            specs.append(
                SensorSpec.infrared(len(specs), (i + 0.5) * bay, side, name=f"ir-{i}{tag}")
            )
    for i in range(1, n_bays, 2):
        for side, tag in sides:
            specs.append(
                SensorSpec.ultrasonic(len(specs), (i + 0.5) * bay, side, name=f"us-{i}{tag}")
            )
    specs.append(SensorSpec.ultrasonic(len(specs), L, "front", name="us-front"))
    if extra_ir:
        for i in range(n_bays):
            for side, tag in sides:
                specs.append(SensorSpec.infrared(len(specs), i * bay, side, name=f"irx-{i}{tag}"))
        for j, deg in enumerate((-22.5, -7.5, 7.5, 22.5)):
            specs.append(
                SensorSpec.infrared(
                    len(specs), L, "front", name=f"irx-front{j}", mount_angle=math.radians(deg)
                )
            )
    out = tuple(specs)
    validate_layout(out, L)
    return out


def skin_layout(
    L: float = 4.88,
    n_bays: int = 10,
    per_side: int = SKIN_PER_SIDE,
    *,
    right=None,
    left=None,
    sonars: bool = True,
    threshold: float = IR_THRESHOLD,
) -> tuple[SensorSpec, ...]:
    """A dense IR skin on both sides of the arm, optionally with the paper's sonars.

    * IR: by default ``per_side`` stations evenly along the arm, at the centres of
      ``per_side`` equal intervals, s_j = (j + 0.5) · L / per_side, each with one sensor on
      side +1 (id 2j, ``skin-jR``) and one on side −1 (id 2j + 1, ``skin-jL``). With
      ``right`` / ``left`` the stations of each side are given instead (m, in [0, L]); ids
      then run over the right side's stations, then the left side's, in the given order.
    * ``sonars``: the testbed's 11 ultrasonic sensors (pairs on the odd bays, one at the
      front; :func:`testbed_layout`), ids continuing after the IR.

    Every IR has the testbed's model (§4.2: 7.5° half-angle, ``threshold`` default 4 in).

    Parameters
    ----------
    L : float
        Backbone length (m).
    n_bays : int
        Number of bays (places the sonars).
    per_side : int
        Evenly spaced IR stations per side (>= 1), used when ``right`` and ``left`` are None.
    right, left : array_like, shape (k,), optional
        Explicit IR stations (m) on side +1 and side −1; give both or neither.
    sonars : bool
        Keep the paper's 11 sonars.
    threshold : float
        IR detection threshold (m).

    Returns
    -------
    tuple[SensorSpec, ...]
        Validated with :func:`validate_layout` (without the bus's 256 limit: see
        :func:`console.testbed.modules.bus_layout` for how many buses it needs) and
        :func:`check_overlap`.

    Raises
    ------
    ValueError
        Bad counts or stations (non-finite, off the mechanism), overlapping sensors.
    """
    L = positive("L", L)
    n_bays = count("n_bays", n_bays, 1)
    if (right is None) != (left is None):
        raise ValueError("Expected both `right` and `left` stations, or neither")
    specs: list[SensorSpec] = []
    if right is None:
        per_side = count("per_side", per_side, 1)
        for j in range(per_side):
            s = (j + 0.5) * L / per_side
            specs.append(SensorSpec.infrared(len(specs), s, 1, name=f"skin-{j}R",
                                             threshold=threshold))  # fmt: skip
            specs.append(SensorSpec.infrared(len(specs), s, -1, name=f"skin-{j}L",
                                             threshold=threshold))  # fmt: skip
    else:
        for side, tag, stations in ((1, "R", right), (-1, "L", left)):
            st = finite_array(f"{'right' if side > 0 else 'left'} stations", stations, (None,))
            for j, s in enumerate(st.tolist()):
                specs.append(SensorSpec.infrared(len(specs), s, side, name=f"skin-{j}{tag}",
                                                 threshold=threshold))  # fmt: skip
    if sonars:
        for sp in testbed_layout(L, n_bays):
            if sp.kind == "us":
                specs.append(replace(sp, id=len(specs)))
    out = tuple(specs)
    validate_layout(out, L, max_sensors=max(len(out), 1))
    check_overlap(out)
    return out


def named_layout(
    name: str, L: float = 4.88, n_bays: int = 10, *, extra_ir: bool = False, **skin
) -> tuple[SensorSpec, ...]:
    """The named layout (:data:`LAYOUTS`): ``"testbed"`` (:func:`testbed_layout`, with
    ``extra_ir``) or ``"skin"`` (:func:`skin_layout`, keyword arguments passed on)."""
    if name == "testbed":
        if skin:
            raise ValueError(f"Expected no skin parameters for the testbed layout, got {skin}")
        return testbed_layout(L, n_bays, extra_ir)
    if name == "skin":
        return skin_layout(L, n_bays, **skin)
    raise ValueError(f"Expected a sensor layout in {LAYOUTS}, got {name!r}")


def check_overlap(specs: Sequence[SensorSpec], min_pitch: float = MIN_SENSOR_PITCH) -> None:
    """Refuse two sensors of one kind looking the same way at (almost) the same station.

    Two sensors overlap when they have the same kind, side and mount angle and their
    stations are less than ``min_pitch`` (m) apart along the arm (an IR and a sonar may
    share a station, as on the paper's boards; front sensors fanned at different mount
    angles do not overlap).

    Raises
    ------
    ValueError
        Naming the two sensors (ids, names, stations and side).
    """
    min_pitch = non_negative("min_pitch", min_pitch)
    groups: dict[tuple, list[SensorSpec]] = {}
    for sp in specs:
        groups.setdefault((sp.kind, sp.side, sp.mount_angle), []).append(sp)
    for (kind, side, _), members in groups.items():
        members = sorted(members, key=lambda x: (x.s, x.id))
        for a, b in itertools.pairwise(members):
            if b.s - a.s < min_pitch:
                raise ValueError(
                    f"Expected sensors of one kind and side at least {min_pitch * 1e3:g} mm "
                    f"apart, got {kind} sensors {a.id} ({a.name!r}, s = {a.s:g} m) and "
                    f"{b.id} ({b.name!r}, s = {b.s:g} m) on side {side} overlapping"
                )


def validate_layout(
    specs: Sequence[SensorSpec], length: float | None, *, max_sensors: int = MAX_SENSORS
) -> None:
    """Refuse a bad sensor layout with a ValueError that says what is wrong.

    Checks: every item is a SensorSpec; at most ``max_sensors`` sensors (the bus addresses
    256); unique ids; every ``s`` on the mechanism, in [0, ``length``] m (skipped when
    ``length`` is None).
    """
    length = math.inf if length is None else positive("length", length)
    max_sensors = count("max_sensors", max_sensors, 1)
    for sp in specs:
        if not isinstance(sp, SensorSpec):
            raise ValueError(f"Expected `specs` to hold SensorSpec values, got {type(sp).__name__}")
    if len(specs) > max_sensors:
        raise ValueError(
            f"Expected at most {max_sensors} sensors (bus address space), got {len(specs)}"
        )
    ids = [sp.id for sp in specs]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ValueError(f"Expected unique sensor ids, got duplicates {dup}")
    off = [sp.id for sp in specs if sp.s > length * (1.0 + 1e-12)]
    if off:
        raise ValueError(
            f"Expected every sensor's `s` in [0, L] = [0, {length:g}] m (on the mechanism), "
            f"got sensors {off} beyond the end"
        )


# -- poses --------------------------------------------------------------------------------


def sensor_poses(backbone: Backbone, specs) -> tuple[np.ndarray, np.ndarray]:
    """Positions and measurement axes of sensors riding on a backbone.

    Parameters
    ----------
    backbone : Backbone
        The realised (fitted) backbone; sensors sit at ``backbone.at(spec.s)``.
    specs : sequence of SensorSpec, or SensorArray
        The sensors (k of them).

    Returns
    -------
    positions : ndarray, shape (k, 2)
        Sensor positions (x, y) (m).
    axes : ndarray, shape (k, 2)
        Unit measurement axes: side · n, or u for front sensors, turned by mount_angle.
    """
    arr = specs if isinstance(specs, SensorArray) else SensorArray.from_specs(specs)
    return arr.poses(backbone)


# -- readings -----------------------------------------------------------------------------


@dataclass(frozen=True)
class SensorReading:
    """One sensor's reading at one time (see the module docstring for the models).

    Attributes
    ----------
    id : int
        Sensor id.
    kind : str
        ``"ir"`` or ``"us"``.
    t : float
        World time of the reading (s).
    distance : float
        US: the reported range (m), inf for no echo. IR: NaN (binary sensor).
    detected : bool
        IR: presence reported. US: an echo was received (distance finite).
    too_close : bool
        US: the obstacle is inside the blind zone (distance reports min_range).
    true_distance : float
        Ground truth for display/debug: nearest obstacle point in the cone (m), inf if
        none within max_range.
    point : tuple[float, float] or None
        Ground-truth hit point (x, y) (m), for display/debug.
    obstacle_id : str or None
        Ground-truth obstacle hit, for display/debug.
    """

    id: int
    kind: str
    t: float
    distance: float
    detected: bool
    too_close: bool
    true_distance: float
    point: tuple[float, float] | None
    obstacle_id: str | None


@dataclass(frozen=True, eq=False)
class Sweep:
    """Readings of k sensors taken together (arrays in sensor order).

    Attributes
    ----------
    t : float
        World time (s).
    ids : ndarray, shape (k,)
        Sensor ids (int).
    kinds : tuple[str, ...]
        Sensor kinds.
    distance : ndarray, shape (k,)
        US reported range (m), inf for no echo; NaN for IR.
    detected : ndarray, shape (k,)
        IR presence / US echo received (bool).
    too_close : ndarray, shape (k,)
        US blind-zone flag (bool).
    true_distance : ndarray, shape (k,)
        Ground-truth nearest point in each cone (m), inf if none in range.
    point : ndarray, shape (k, 2)
        Ground-truth hit points (m), NaN where none.
    obstacle : ndarray, shape (k,)
        Ground-truth obstacle hit per sensor: index into ``world_ids``, −1 for none.
    world_ids : tuple[str, ...]
        Obstacle ids of the world that was sensed, in index order.
    """

    t: float
    ids: np.ndarray
    kinds: tuple[str, ...]
    distance: np.ndarray
    detected: np.ndarray
    too_close: np.ndarray
    true_distance: np.ndarray
    point: np.ndarray
    obstacle: np.ndarray
    world_ids: tuple[str, ...]

    @property
    def obstacle_ids(self) -> tuple[str | None, ...]:
        """Ground-truth obstacle id per sensor (k,), None where none is in range."""
        return tuple(self.world_ids[j] if j >= 0 else None for j in self.obstacle.tolist())

    @property
    def no_echo(self) -> np.ndarray:
        """Ultrasonic sensors that heard no echo (k,) bool (False for IR)."""
        return np.isinf(self.distance)

    def __len__(self) -> int:
        return self.ids.shape[0]

    def __getitem__(self, i: int) -> SensorReading:
        j = int(self.obstacle[i])
        hit = j >= 0
        p = self.point[i]
        return SensorReading(
            int(self.ids[i]), self.kinds[i], self.t, float(self.distance[i]),
            bool(self.detected[i]), bool(self.too_close[i]), float(self.true_distance[i]),
            (float(p[0]), float(p[1])) if hit else None, self.world_ids[j] if hit else None,
        )  # fmt: skip

    def readings(self) -> tuple[SensorReading, ...]:
        """All readings as values."""
        return tuple(self[i] for i in range(len(self)))


# -- the batched sensor array -------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SensorArray:
    """A validated layout packed into arrays for vectorised poses and sweeps.

    Attributes
    ----------
    specs : tuple[SensorSpec, ...]
        The sensors, in sweep order (k of them).
    """

    specs: tuple[SensorSpec, ...]

    def __post_init__(self):
        sp = tuple(self.specs)
        object.__setattr__(self, "specs", sp)
        f = np.array  # the packed per-sensor fields, each of shape (k,)
        self._set("ids", f([x.id for x in sp], dtype=np.int64))
        self._set("s", f([x.s for x in sp], dtype=float))
        self._set("front", f([x.side == "front" for x in sp], dtype=bool))
        self._set("side", f([0.0 if x.side == "front" else float(x.side) for x in sp]))
        self._set("cos_m", np.cos(f([x.mount_angle for x in sp], dtype=float)))
        self._set("sin_m", np.sin(f([x.mount_angle for x in sp], dtype=float)))
        # The axis as a linear map of the normal n = (n_x, n_y): axis = n ⊙ A + (n_y, n_x) ⊙ B
        # per row (see _axes), each product equal, bit for bit, to the nominal-then-rotate
        # form: side σ·n turned clockwise by m gives A = σ (cos m, cos m), B = σ (sin m,
        # −sin m); the tangent u = (−n_y, n_x) gives A = (sin m, sin m), B = (−cos m, cos m).
        fr, sd, cm, sm = self.front, self.side, self.cos_m, self.sin_m
        a = np.where(fr, sm, sd * cm)
        self._set("_rot_a", np.stack([a, a], axis=-1).reshape(-1, 2))
        b0, b1 = np.where(fr, -cm, sd * sm), np.where(fr, cm, -(sd * sm))
        self._set("_rot_b", np.stack([b0, b1], axis=-1).reshape(-1, 2))
        ha = f([x.half_angle for x in sp], dtype=float)
        self._set("cos_a", np.cos(ha))
        self._set("sin_a", np.sin(ha))
        self._set("min_range", f([x.min_range for x in sp], dtype=float))
        self._set("max_range", f([x.max_range for x in sp], dtype=float))
        self._set("us", f([x.kind == "us" for x in sp], dtype=bool))
        self._set("accuracy", f([x.accuracy for x in sp], dtype=float))
        self._set("fp", f([x.false_positive for x in sp], dtype=float))
        self._set("fn", f([x.false_negative for x in sp], dtype=float))
        object.__setattr__(self, "kinds", tuple(x.kind for x in sp))
        object.__setattr__(self, "_all_ir", bool(sp) and not self.us.any())
        object.__setattr__(self, "_all_us", bool(sp) and bool(self.us.all()))
        object.__setattr__(self, "_s_min", float(self.s.min()) if sp else 0.0)
        object.__setattr__(self, "_s_max", float(self.s.max()) if sp else 0.0)
        # IR without false readings: u >= 0 always holds and u < 0 never does (u in [0, 1)).
        object.__setattr__(self, "_exact_ir", not (self.fp.any() or self.fn.any()))
        self._set("_nan", np.full(len(sp), np.nan))  # the IR distance, shared read-only

    def _set(self, name: str, arr: np.ndarray) -> None:
        arr = arr.reshape(-1) if arr.ndim < 1 else arr  # (a 1-D array stays the owner)
        arr.setflags(write=False)
        object.__setattr__(self, name, arr)

    @classmethod
    def from_specs(
        cls,
        specs: Sequence[SensorSpec],
        length: float | None = None,
        *,
        max_sensors: int = MAX_SENSORS,
    ) -> SensorArray:
        """Validate a layout (:func:`validate_layout`; ``s`` checked when ``length`` given)."""
        specs = tuple(specs)
        validate_layout(specs, length, max_sensors=max_sensors)
        return cls(specs)

    @classmethod
    def testbed(cls, L: float = 4.88, n_bays: int = 10, extra_ir: bool = False) -> SensorArray:
        """The packed :func:`testbed_layout`."""
        return cls(testbed_layout(L, n_bays, extra_ir))

    @classmethod
    def skin(cls, L: float = 4.88, n_bays: int = 10, **kwargs) -> SensorArray:
        """The packed :func:`skin_layout` (keyword arguments passed on)."""
        return cls(skin_layout(L, n_bays, **kwargs))

    def __len__(self) -> int:
        return len(self.specs)

    def select(self, kind: str) -> SensorArray:
        """The sub-array of one kind (``"ir"`` or ``"us"``), in the same order."""
        if kind not in KINDS:
            raise ValueError(f"Expected `kind` in {KINDS}, got {kind!r}")
        return SensorArray(tuple(x for x in self.specs if x.kind == kind))

    def poses(self, backbone: Backbone) -> tuple[np.ndarray, np.ndarray]:
        """Positions (k, 2) m and unit axes (k, 2) on ``backbone`` (see :func:`sensor_poses`)."""
        if not isinstance(backbone, Backbone):
            raise ValueError(f"Expected `backbone` to be a Backbone, got {type(backbone).__name__}")
        fr = backbone.at(self.s)  # raises if any s is off the mechanism
        return self._axes(fr.points, fr.theta)[:2]

    def _axes(self, points, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (k, 2), unit axes (k, 2) and normals n(θ) (k, 2) from the backbone
        points (k, 2) and angles θ (k,) at the sensors."""
        sin, cos = np.sin(theta), np.cos(theta)  # contiguous (a strided out= may round apart)
        nrm = np.empty((theta.shape[0], 2))  # n = ∂u/∂θ = (cos θ, −sin θ)
        nrm[:, 0] = cos
        np.negative(sin, out=nrm[:, 1])
        # σ n (side) or u = (sin θ, cos θ) = (−n_y, n_x) (front, (2.3)-(2.4)), turned
        # clockwise by the mount angle m: (x cos m + y sin m, −x sin m + y cos m).
        axes = nrm * self._rot_a
        axes += nrm[:, ::-1] * self._rot_b
        return points, axes, nrm

    def _poses(self, backbone: Backbone) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_axes` on ``backbone`` (positions, axes, normals), for hot loops.

        The values of :meth:`poses`, bit for bit, without its input checks when every
        sensor lies on the backbone (else the checked path, which raises).
        """
        s = backbone.s
        if self.s.size == 0 or self._s_min < s[0] or self._s_max > s[-1]:
            fr = backbone.at(self.s)
            return self._axes(fr.points, fr.theta)
        pts = backbone.points
        q = self.s
        xy = np.empty((q.shape[0], 2))
        xy[:, 0] = np.interp(q, s, pts[:, 0])  # linear, as Backbone.at
        xy[:, 1] = np.interp(q, s, pts[:, 1])
        return self._axes(xy, np.interp(q, s, backbone.theta))

    def sweep(self, world: PlacedWorld, backbone: Backbone, rng: np.random.Generator) -> Sweep:
        """Read every sensor on ``backbone`` in ``world`` (poses, then :meth:`measure`)."""
        pos, ax = self.poses(backbone)
        return self.measure(world, pos, ax, rng)

    def measure(self, world: PlacedWorld, positions, axes, rng: np.random.Generator) -> Sweep:
        """Read every sensor at given poses (§3.2 cone model, §4.2 US / IR models).

        Parameters
        ----------
        world : PlacedWorld
            The obstacles at the time of the reading.
        positions : array_like, shape (k, 2)
            Sensor positions (m).
        axes : array_like, shape (k, 2)
            Unit measurement axes.
        rng : numpy.random.Generator
            Source of the US noise and IR false readings (k normals, then k uniforms).
        """
        if not isinstance(world, PlacedWorld):
            raise ValueError(f"Expected `world` to be a PlacedWorld, got {type(world).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"Expected `rng` to be a numpy.random.Generator, got {type(rng)}")
        k = len(self.specs)
        pos = finite_array("positions", positions, (k, 2))
        ax = finite_array("axes", axes, (k, 2))
        n = np.hypot(ax[:, 0], ax[:, 1])
        if np.any(np.abs(n - 1.0) > 1e-9):
            raise ValueError("Expected `axes` to be unit vectors")
        return self._measure(world, pos, ax, rng)

    def _measure(self, world, pos, ax, rng) -> Sweep:
        """:meth:`measure` without input checks."""
        hits = world._cone_query(pos, ax, self.cos_a, self.sin_a, self.max_range)
        d = hits.distance
        distance, detected, too_close = self._model(d, rng)
        return Sweep(
            world.t, self.ids, self.kinds, distance, detected, too_close, d, hits.point,
            hits.obstacle, hits.ids,
        )  # fmt: skip

    def _read(self, world, pos, ax, rng) -> tuple[np.ndarray, np.ndarray]:
        """(distance, detected) of :meth:`_measure`, without building a :class:`Sweep`.

        The same cone distances, the same random draws and the same models, bit for bit;
        the ground-truth points and obstacles are not looked up (a fast loop reading the
        binary sensors needs only these two arrays). For an all-IR array the distance is
        one shared read-only array of NaN.
        """
        d = world._cone_distance(pos, ax, self.cos_a, self.sin_a, self.max_range)
        if self._all_ir:
            return self._nan, self._ir_detected(d, rng)
        distance, detected, _ = self._model(d, rng)
        return distance, detected

    def _ir_detected(self, d, rng) -> np.ndarray:
        """``detected`` (k,) of :meth:`_model` for an all-IR array (the same draws)."""
        k = d.shape[0]
        rng.standard_normal(k)  # drawn and unused, as in _model
        u = rng.random(k)
        ir_true = np.isfinite(d)
        ir_true &= d >= self.min_range
        if self._exact_ir:
            return ir_true
        return np.where(ir_true, u >= self.fn, u < self.fp)

    def _model(self, d, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Measurement models on true cone distances d (k,) (m, inf: none in range).

        Draws k standard normals, then k uniforms from ``rng`` (whatever the kinds, so a
        seeded sequence does not depend on which sensors see something). Returns the
        reported distance (k,), detected (k,) and too_close (k,) of :class:`Sweep`.
        """
        k = d.shape[0]
        z = rng.standard_normal(k)
        u = rng.random(k)
        in_range = np.isfinite(d)
        if self._all_ir:  # the same values as the general case below, in fewer steps
            too_close = np.zeros(k, dtype=bool)
            distance = np.full(k, np.nan)
        else:
            # Ultrasonic: blind zone → min_range flagged; else d (1 + σ z); none → inf.
            too_close = self.us & in_range & (d < self.min_range)
            us_dist = np.where(too_close, self.min_range, d * (1.0 + self.accuracy * z))
            distance = np.where(self.us, np.where(in_range, us_dist, np.inf), np.nan)
            if self._all_us:
                return distance, in_range, too_close
        # Infrared: presence within the threshold, flipped by the false-reading rates.
        ir_true = in_range & (d >= self.min_range)
        ir_det = np.where(ir_true, u >= self.fn, u < self.fp)
        detected = ir_det if self._all_ir else np.where(self.us, in_range, ir_det)
        return distance, detected, too_close


testbed_layout.__test__ = False  # its name starts with "test"; keep pytest from collecting it
