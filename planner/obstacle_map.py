"""A short-term obstacle map: what the ultrasonic cones and the infrared sensors saw, fused
in the base frame, aged, and cleared where later readings see free space (§3.2, §4.2).

The paper's planners forget a reading as soon as the next one arrives; its conclusion names
the fusion of ultrasonic and infrared data as future work. This map keeps what the sensors
saw for a short time so an obstacle seen a moment ago, or now sitting between two sensor
stations, is still known. It is pure numpy: no clocks, I/O or threads; the caller feeds it
the readings of each fast cycle with the sensor poses they were taken at.

Sensor cones (§3.2)
-------------------
A sensor at position p (m, base frame) with unit measurement axis a, a⊥ = (−a_y, a_x), beam
half-angle α and a range ρ_max covers the sector

.. math::

    C(p, a, α, ρ_{max}) = \\{\\, p + ρ\\,e(φ) : 0 ≤ ρ ≤ ρ_{max},\\ |φ| ≤ α \\,\\},
    \\qquad e(φ) = \\cos φ\\, a + \\sin φ\\, a_⊥ .

A point q lies in it iff ρ = |q − p| ≤ ρ_max and (q − p)·a ≥ ρ cos α.

What a reading says
-------------------
* **Ultrasonic echo at range r** (§4.2: the nearest obstacle point in the 20° cone, α = 10°,
  reported as if on the axis): the point lies somewhere on the arc A(r) = {p + r e(φ) :
  |φ| ≤ α}. It becomes n = ``arc_points`` map points at φ_j = −α + 2α j/(n − 1),
  j = 0 … n − 1 (φ = 0 for n = 1), each with uncertainty

  .. math::

      σ_j = \\sqrt{(ε r)^2 + (r\\,Δφ / 2)^2}, \\qquad Δφ = 2α/(n − 1)\\ (2α \\text{ for } n = 1),

  ε the sensor's 1-sigma relative accuracy (2 %): range noise and half the arc spacing.
  Nothing is closer than r inside the cone, so the sector C(p, a, α, r (1 − κ ε)) is
  **free**, κ = ``range_margin`` sigmas short of the echo so range noise alone never
  clears the arc the previous echo left.
* **Ultrasonic echo in the blind zone** (reported r = r_min): something is closer than
  r_min; the arc is placed at r_min and nothing is free.
* **No echo**: the whole cone C(p, a, α, ρ_max) is free (ρ_max = 2.5 m).
* **Infrared detection** (binary, §4.2: something within T = 4 in ≈ 0.1016 m in the
  narrower cone): one point on the axis at depth β T, β = ``ir_depth``, with
  σ = T √(max(β, 1 − β)² + tan² α) (where in [0, T] along the axis and how far off it
  the point may be). Nothing is free.
* **Silent infrared**: its sector C(p, a, α, T) — the axis segment [p, p + T a] with the
  cone's width — is free.

Weight, decay and clearing
--------------------------
Point i holds its position q_i, the time t_i it was last seen, an uncertainty σ_i (m), its
source sensor and a confidence c_i ∈ (0, 1] (1 when seen). Its weight at time t decays
linearly with age over the decay time τ = ``decay_s``:

.. math::

    w_i(t) = c_i \\, \\max\\left(0,\\ 1 − \\frac{t − t_i}{τ}\\right) \\in [0, 1].

Each reading whose free sector contains q_i multiplies c_i by γ = ``clear_factor``
(γ = 0: one free reading removes the point). A point is dropped once t − t_i ≥ τ or
c_i < c_min = ``drop_below``: a point nothing sees free again stays exactly τ seconds.
Within one update the free sectors act first, the new evidence second (a point seen now
is kept even where another sensor's cone calls it free: the positive reading wins).

A new point refreshes the point its sensor (and arc index) made last instead of adding
one when it lies within ρ_m = max(``merge_radius``, κ ε r) of it: t_i ← t, c_i ← 1, and
q_i stays where it is. A fixed obstacle seen every cycle is one point per sensor, not a
growing trail; a sensor sliding past an obstacle leaves a point every ρ_m where it saw
it, not one dragged along with the sensor.
The map holds at most ``max_points`` points; beyond that the lowest weights (the oldest or
least confident) are dropped first, the older first among equal weights.

Station query (for the PSM)
---------------------------
:meth:`ObstacleMap.station_hits` says which sensor stations have a mapped point in front
of them: station k (pose p_k, a_k) is hit when a point lies in the rectangle

.. math::

    S_k = \\{\\, p_k + λ a_k + μ a_⊥ : 0 ≤ λ ≤ ℓ_k,\\ |μ| ≤ h_k \\,\\},

the station's reach ℓ_k along its axis, widened to ±h_k along the arm (half the gap to the
neighbouring stations), so the strip along each side of the arm is covered between the
stations too.

Cost (the model above, exactly)
-------------------------------
The fast loop updates the map every cycle, so the tests above are culled without changing a
result: each sensor row remembers where it was last tested against every point, the few
points near it then and how far all the others were (``ObstacleMap._triage``); until it has
moved about ``_CLEARANCE_PAD`` or a point was added near it, its free sector is tested
against those few points only, or not at all; and those few are tested again only once the
cone has moved (by the triangle inequality, its translation plus its range times the turn
of its axis) as far as they were from it at their last test. The points a sector holds
are taken from that test itself, so a reading whose cone reaches a point it remembers is
not tested against every point. :class:`StationWatch` does the same for the station
rectangles asked about every cycle. Points found near are tested with the very sums of the
full test, so the points, weights and hits are those of testing every pair.

Shapes and units: positions (k, 2) and points (M, 2) in m, base frame (x, y); axes unit
vectors; times in s; weights dimensionless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from planner._checks import count, finite_array
from planner.bounds import Bounds
from planner.sensors import SensorArray

#: The valid range of every real-valued field of :class:`ObstacleMapConfig` (field name ->
#: Bounds), checked by its ``__post_init__``. Read-only; import it to expose a field elsewhere
#: (a setting, a scenario key) with the same range.
OBSTACLE_MAP_BOUNDS: MappingProxyType[str, Bounds] = MappingProxyType(
    {
        "decay_s": Bounds.positive(),
        "merge_radius": Bounds.non_negative(),
        "clear_factor": Bounds(0.0, 1.0, True, False),
        "drop_below": Bounds(0.0, 1.0, False, True),
        "range_margin": Bounds.non_negative(),
        "ir_depth": Bounds(0.0, 1.0, True, True),
    }
)

_AXIS_TOLERANCE = 1e-6
"""|‖a‖ − 1| allowed for a measurement axis (the poses come from sin/cos)."""

_DENSE_PAIRS = 4096
"""Up to this many sensor-point pairs the free-cone and station tests take every pair as
(k, M) arrays: cheaper than culling (:func:`_near_pairs`) for a small map and few sensors."""

_CLEARANCE_PAD = 0.05
"""How much farther (m) than the largest radius a sensor was tested with its exact test looks
for points (when it culls by slabs): the clearance it leaves lets the sensor move about this
far before it is tested again against every point (see ``ObstacleMap._triage``)."""

_CLEARANCE_SHRINK = 1e-9
"""Relative margin taken off every computed clearance, so rounding in the distances can never
skip a test that would have found a point."""

_FEW_IN_PYTHON = 4
"""Up to this many readings (or stations) that need testing against their candidates only
are tested one by one on floats; more, as arrays."""

_FEW_REFRESHES = 24
"""Up to this many new points in an update (an IR detection makes one, an echo
``arc_points``) are first tried, on floats, as refreshes of their sensors' last points
(fewer small numpy calls than the vectorised merge)."""

_MAX_CANDIDATES = 64
"""Most points a sensor row remembers as near it (``ObstacleMap._triage``); with more, it
keeps the nearest and is tested against every point once it has moved as far as the next
(the points it remembers that the map no longer holds are forgotten first)."""

_CONE_ANGLE_PAD = 3.0 * math.sqrt(2.0 * _AXIS_TOLERANCE)
"""How far (rad) a cone tested with an axis off unit length by up to ``_AXIS_TOLERANCE``
(and the slack below) may reach beyond its half-angle, with room to spare: the candidates'
gap G_k (``ObstacleMap._triage``) is taken this much times (ρ_max + ``_CLEARANCE_PAD``)
short."""

_CONE_SLACK = 1e-12
"""Slack (m) of the cone test (q − p)·a ≥ ρ cos α, so the arc points a sensor put at ±α
exactly are inside its own cone despite rounding."""


@dataclass(frozen=True)
class ObstacleMapConfig:
    """The map's parameters (see the module docstring for each symbol).

    Attributes
    ----------
    decay_s : float
        τ (s, > 0): a point nothing sees again is forgotten this long after it was seen.
        Default 2 s (assumed; the escalation hold is 2 s too).
    max_points : int
        Most points held (≥ 1); default 1000.
    arc_points : int
        n, points per ultrasonic echo arc (≥ 1); default 5 (every 5° over the 20° cone).
    merge_radius : float
        ρ_m (m, ≥ 0): a sensor's new point this close to its last one refreshes it; 0.03 m.
    clear_factor : float
        γ in [0, 1): confidence kept per reading that sees the point's place free; 0.5.
    drop_below : float
        c_min in (0, 1]: a point whose confidence falls below this is dropped; 0.05 (five
        free readings at γ = 0.5).
    range_margin : float
        κ (≥ 0): an echo at r frees the cone closer than r (1 − κ ε); default 3 sigmas.
    ir_depth : float
        β in [0, 1]: an infrared detection is put at β T along the axis; default 0.5.
    """

    decay_s: float = 2.0
    max_points: int = 1000
    arc_points: int = 5
    merge_radius: float = 0.03
    clear_factor: float = 0.5
    drop_below: float = 0.05
    range_margin: float = 3.0
    ir_depth: float = 0.5

    def __post_init__(self):
        for name, bounds in OBSTACLE_MAP_BOUNDS.items():
            object.__setattr__(self, name, bounds.check(name, getattr(self, name)))
        object.__setattr__(self, "max_points", count("max_points", self.max_points, 1))
        object.__setattr__(self, "arc_points", count("arc_points", self.arc_points, 1))


class ObstacleMap:
    """The short-term map of obstacle points seen by one sensor layout (module docstring).

    Mutable: :meth:`update` adds the evidence of one cycle's readings in place. The read
    methods return fresh arrays the caller may keep.

    Parameters
    ----------
    sensors : SensorArray
        The layout: kinds, beam half-angles, ranges and accuracies, indexed by row.
    config : ObstacleMapConfig, optional
        The parameters; default ``ObstacleMapConfig()``.
    t0 : float
        Time of the empty map (s).
    """

    def __init__(self, sensors: SensorArray, config: ObstacleMapConfig | None = None,
                 t0: float = 0.0):  # fmt: skip
        if not isinstance(sensors, SensorArray):
            raise ValueError(
                f"Expected `sensors` to be a SensorArray, got {type(sensors).__name__}"
            )
        config = ObstacleMapConfig() if config is None else config
        if not isinstance(config, ObstacleMapConfig):
            raise ValueError(
                f"Expected `config` to be an ObstacleMapConfig, got {type(config).__name__}"
            )
        self.sensors, self.config = sensors, config
        self._t = float(finite_array("t0", t0, ()))
        k, n = len(sensors), config.arc_points
        half = np.array([sp.half_angle for sp in sensors.specs], dtype=float)
        self._half = half
        self._tan_a = np.tan(half)
        # The echo arc: directions e(φ_j) = cos φ_j a + sin φ_j a⊥ per sensor, (k, n) each.
        frac = np.linspace(-1.0, 1.0, n) if n > 1 else np.zeros(1)
        phi = half[:, None] * frac[None, :]
        self._arc_cos, self._arc_sin = np.cos(phi), np.sin(phi)
        spacing = 2.0 * half / (n - 1) if n > 1 else 2.0 * half
        self._arc_half_gap = 0.5 * spacing  # r Δφ / 2 per metre of range, (k,)
        beta = config.ir_depth
        self._ir_sigma = sensors.max_range * np.hypot(max(beta, 1.0 - beta), self._tan_a)
        # Per sensor and arc index: the index of the point it made last (−1: none or gone).
        self._slot = np.full((k, n), -1, dtype=np.int64)
        self._ir_depth_m = beta * sensors.max_range  # β T per sensor (m)
        self._ir_depth_f = self._ir_depth_m.tolist()
        cos_l, sin_l = self._arc_cos.tolist(), self._arc_sin.tolist()
        self._arc_cs = [list(zip(c, s, strict=True)) for c, s in zip(cos_l, sin_l, strict=True)]
        self._next_id = 0
        self._oldest = np.inf  # a lower bound of every t_i (s), see _update
        # Per sensor row (see _triage): P_k (m), D_k (m; −inf: not looked yet), C_k (tuples
        # (id, x, y)), and the largest radius (m) it was tested with.
        self._ref = np.zeros((k, 2))
        self._clearance = np.full(k, -np.inf)
        self._near = _NearPoints(k)  # C_k
        self._quick = np.full(k, -np.inf)  # E_k ≤ D_k: no point at all is nearer (m)
        self._query_r = np.zeros(k)
        # Per sensor row: the pose Q_k, B_k its candidates were last tested at and G_k, a
        # distance every candidate kept from the sector C(Q_k, B_k, α, ρ_max) (m; −inf: test
        # them), less the margin (m) that covers rounding and axes off unit length.
        self._cand_p = np.zeros((k, 2))
        self._cand_a = np.zeros((k, 2))
        self._cand_g = np.full(k, -np.inf)
        r_max = sensors.max_range
        self._cand_margin = 1e-12 + (r_max + _CLEARANCE_PAD) * _CONE_ANGLE_PAD
        self._r_max_f = r_max.tolist()
        self._xy = np.zeros((0, 2))
        self._sorted = None  # (axis, order, sorted coordinate) of _xy, see _slabs
        self._seen = np.zeros(0)
        self._conf = np.zeros(0)
        self._lent = False  # _seen and _conf are held by a table_parts() caller too
        self._sigma = np.zeros(0)
        self._src = np.zeros(0, dtype=np.int64)
        self._id = np.zeros(0, dtype=np.int64)

    # -- reads --------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Time of the last update (s): ages and weights are taken at it."""
        return self._t

    def __len__(self) -> int:
        return self._id.size

    def points(self) -> np.ndarray:
        """Every point held, shape (M, 2) (m, base frame), oldest first."""
        return self._xy.copy()

    def weights(self) -> np.ndarray:
        """w_i at :attr:`t`, shape (M,), in [0, 1]."""
        return self._weights()

    def confident_points(self, min_weight: float) -> np.ndarray:
        """The points whose weight is at least ``min_weight`` (in [0, 1]), shape (M', 2)."""
        w = Bounds(0.0, 1.0).check("min_weight", min_weight)
        return self._xy[self._weights() >= w]

    def ages(self) -> np.ndarray:
        """t − t_i (s), shape (M,)."""
        return self._t - self._seen

    def uncertainties(self) -> np.ndarray:
        """σ_i (m), shape (M,)."""
        return self._sigma.copy()

    def confidences(self) -> np.ndarray:
        """c_i, shape (M,), in (0, 1]."""
        return self._conf.copy()

    def sources(self) -> np.ndarray:
        """Row (in ``sensors``) of the sensor that made each point, shape (M,)."""
        return self._src.copy()

    def table(self) -> np.ndarray:
        """(M, 3): x (m), y (m), weight per point (the snapshot's ``obstacle_map``)."""
        return table_of(self.table_parts())

    def table_parts(self) -> tuple:
        """What :meth:`table` is made of now, ``(t, τ, xy, t_i, c_i)``: the time (s), the
        decay time (s), the points (M, 2) m and their last-seen times (M,) s and
        confidences (M,), for :func:`table_of` to build the table later (a frame that may
        never be read). Read-only arrays no update writes to afterwards: the map copies
        them before its next write in place, so handing them out costs nothing."""
        self._lent = True
        return (self._t, self.config.decay_s, self._xy, self._seen, self._conf)

    def _own(self) -> None:
        """Before a write in place to t_i or c_i: copy them if :meth:`table_parts` lent
        them out."""
        if self._lent:
            self._seen, self._conf, self._lent = self._seen.copy(), self._conf.copy(), False

    def clear(self) -> None:
        """Forget every point."""
        self._keep(np.zeros(self._id.size, dtype=bool))
        self._slot.fill(-1)
        self._oldest = np.inf

    def _weights(self) -> np.ndarray:
        return _weights(self._t, self.config.decay_s, self._seen, self._conf)

    # -- update -------------------------------------------------------------------------
    def update(self, t: float, rows, positions, axes, ranges, detected) -> None:
        """Add the evidence of the readings taken since the last update (in place).

        Parameters
        ----------
        t : float
            Time of the readings (s), not earlier than :attr:`t`.
        rows : array_like of int, shape (k,)
            The readings' sensors (rows of ``sensors``), each at most once; k may be 0.
        positions : array_like, shape (k, 2)
            Sensor positions when read (m, base frame).
        axes : array_like, shape (k, 2)
            Unit measurement axes when read.
        ranges : array_like, shape (k,)
            Ultrasonic rows: the reported range (m, ≥ 0; ``inf`` for no echo; the blind
            zone reports ``min_range``). Infrared rows: ignored (NaN is fine).
        detected : array_like of bool, shape (k,)
            Infrared rows: presence. Ultrasonic rows: ignored (an echo is a finite range).
        """
        t = float(finite_array("t", t, ()))
        if t < self._t:
            raise ValueError(f"Expected `t` >= the last update's time {self._t!r} s, got {t!r}")
        rows, pos, ax, rng, det = self._checked(rows, positions, axes, ranges, detected)
        self._update(t, rows, pos, ax, rng, det)

    def _checked(self, rows, positions, axes, ranges, detected):
        k_all = len(self.sensors)
        r = np.asarray(rows)
        if r.ndim != 1 or not (r.size == 0 or np.issubdtype(r.dtype, np.integer)):
            raise ValueError(
                f"Expected `rows` to be integers of shape (k,), got {r.dtype} {r.shape}"
            )
        r = r.astype(np.int64, copy=False)
        k = r.size
        if k and (r.min() < 0 or r.max() >= k_all):
            raise ValueError(
                f"Expected `rows` in [0, {k_all}) (the layout's sensors), got "
                f"[{r.min()}, {r.max()}]"
            )
        if k and np.bincount(r, minlength=k_all).max() > 1:
            raise ValueError("Expected `rows` to name each sensor at most once")
        pos = finite_array("positions", positions, (k, 2))
        ax = finite_array("axes", axes, (k, 2))
        if k and np.max(np.abs(np.hypot(ax[:, 0], ax[:, 1]) - 1.0)) > _AXIS_TOLERANCE:
            raise ValueError("Expected `axes` to be unit vectors")
        try:
            rng = np.asarray(ranges, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"Expected `ranges` to be numeric, got {type(ranges).__name__}"
            ) from exc
        if rng.shape != (k,):
            raise ValueError(f"Expected `ranges` to have shape ({k},), got {rng.shape}")
        us = self.sensors.us[r]
        bad = us & ~(rng >= 0.0)  # NaN and negative ranges (inf is no echo)
        if bad.any():
            raise ValueError(
                "Expected `ranges` of ultrasonic rows to be >= 0 m or inf (no echo), got "
                f"{rng[bad][:3].tolist()} for rows {r[bad][:3].tolist()}"
            )
        det = np.asarray(detected)
        if det.shape != (k,) or (k and det.dtype != bool):
            raise ValueError(f"Expected `detected` to be a bool array of shape ({k},), got "
                             f"{det.dtype} {det.shape}")  # fmt: skip
        return r, pos, ax, rng, det.astype(bool, copy=False)

    def _update(self, t, rows, pos, ax, rng, det) -> None:
        """:meth:`update` on checked arrays."""
        cfg, sensors = self.config, self.sensors
        self._t = t
        # 1. Forget what is too old. Between updates every c_i ≥ c_min (steps 2 and 4 drop
        # the rest), and t − t_i < τ holds for every point while it holds for a lower bound
        # of the t_i: most cycles need not look at the points at all.
        if self._id.size and t - self._oldest >= cfg.decay_s:
            alive = (t - self._seen < cfg.decay_s) & (self._conf >= cfg.drop_below)
            if np.count_nonzero(alive) < alive.size:
                self._keep(alive)
            self._oldest = float(self._seen.min()) if self._id.size else np.inf
        if rows.size == 0:
            return
        us = sensors.us[rows]
        if np.count_nonzero(us):
            min_r, max_r = sensors.min_range[rows], sensors.max_range[rows]
            eps = sensors.accuracy[rows]
            echo = us & np.isfinite(rng)
            blind = echo & (rng <= min_r)
            ir_hit = ~us & det
            # 2. Free space: a silent IR or a no-echo frees its cone to its range, an echo at
            # r frees it closer than r (1 − κ ε); a detection or a blind echo frees nothing.
            free = np.where(us, np.where(echo, rng * (1.0 - cfg.range_margin * eps), max_r),
                            np.where(det, 0.0, max_r))  # fmt: skip
            free = np.where(blind, 0.0, free)
            if not np.count_nonzero(echo):
                echo = None
        else:  # infrared readings only (the same free ranges as above, fewer operations)
            free = np.where(det, 0.0, sensors.max_range[rows])
            ir_hit, echo, min_r, eps = det, None, None, None
        if self._id.size:
            self._clear_free(rows, pos, ax, free)
        # 3. New evidence: echo arcs and IR detection points.
        if echo is not None or np.count_nonzero(ir_hit):
            self._add(t, rows, pos, ax, rng, ir_hit, echo, min_r, eps)
        # 4. The size bound: the lowest weights (oldest, least confident) go first.
        if self._id.size > cfg.max_points:
            w = self._weights()
            order = np.lexsort((self._seen, w))  # ascending weight, then older first
            keep = np.zeros(self._id.size, dtype=bool)
            keep[order[-cfg.max_points :]] = True
            self._keep(keep)

    def _clear_free(self, rows, pos, ax, free) -> None:
        """c_i ← γ^{m_i} c_i, m_i the free sectors containing point i; drop c_i < c_min.

        Only the readings whose sector may hold a point are tested (:meth:`_triage`): those
        whose rows remember the only points that could be in it against these (the same
        sums), the rest against every point.
        """
        work = self._triage(rows, pos, ax, free)
        if work is None:
            return
        few, full = work
        found = self._candidates_inside(rows, pos, ax, free, few) if few.size else None
        if full.size:
            inside = self._full_inside(rows, pos, ax, free, full)
            if inside is not None:
                found = inside if found is None else np.concatenate([found, inside])
        if found is None or found.size == 0:
            return
        m = np.bincount(found, minlength=self._id.size)
        hit = m > 0
        self._own()
        self._conf[hit] *= self.config.clear_factor ** m[hit]
        keep = self._conf >= self.config.drop_below
        if np.count_nonzero(keep) < keep.size:
            self._keep(keep)

    def _candidates_inside(self, rows, pos, ax, free, few) -> np.ndarray | None:
        """The readings ``few`` (int (n,)) against their rows' candidates: the index of the
        point of each (reading, candidate) pair in the reading's free sector (None: none),
        by the sums of the full test; the rows' Q_k, B_k and G_k are set from the same
        differences (:meth:`_triage`)."""
        r, near, cos_a = rows[few], self._near, self.sensors.cos_a
        if few.size <= _FEW_IN_PYTHON:  # on floats: fewer numpy calls
            ids, idx, sin_a = [], [], self.sensors.sin_a
            for j, r_j in zip(few.tolist(), r.tolist(), strict=True):
                cxy, c_ids, c_idx = near.as_lists(r_j)
                inside, gap = _cone_inside(cxy, pos[j], ax[j], cos_a[r_j], sin_a[r_j], free[j],
                                           self._r_max_f[r_j])  # fmt: skip
                for c in inside:
                    ids.append(c_ids[c])
                    idx.append(c_idx[c])
                self._cand_g[r_j] = gap * (1.0 - _CLEARANCE_SHRINK) - self._cand_margin[r_j]
            found = self._current(np.array(ids), np.array(idx)) if ids else None
        else:
            c_used = int(near.n[r].max())
            if c_used == 0:  # none left (gone since): nothing to test
                self._cand_p[r], self._cand_a[r] = pos[few], ax[few]
                self._cand_g[r] = np.inf
                return None
            cxy = near.xy[r, :c_used]  # the places in use
            r_in, c_in, gap = _cones_inside(cxy, pos[few], ax[few], cos_a[r],
                                            self.sensors.sin_a[r], free[few],
                                            self.sensors.max_range[r])  # fmt: skip
            self._cand_g[r] = gap * (1.0 - _CLEARANCE_SHRINK) - self._cand_margin[r]
            found = None
            if r_in.size:
                found = self._current(near.ids[r[r_in], c_in], near.idx[r[r_in], c_in])
        self._cand_p[r], self._cand_a[r] = pos[few], ax[few]
        if found is not None:
            found = found[found >= 0]  # a candidate gone since is in no sector
        return found

    def _full_inside(self, rows, pos, ax, free, full) -> np.ndarray | None:
        """The readings ``full`` (int (n,)) against every point: the index of the point of
        each (reading, point) pair in the reading's free sector (None: none); the rows'
        P_k, C_k and D_k are set from the same distances (:meth:`_pairs`)."""
        if full.size < rows.size:
            rows, pos, ax, free = rows[full], pos[full], ax[full], free[full]
        si, pi, dx, dy, rho2 = self._pairs(self._xy, rows, pos, free, distances=True)
        f2 = free * free
        if si is None:  # every pair, as (k, M) arrays
            n_pts = rho2.shape[1]
            near = (rho2 < f2[:, None]).ravel().nonzero()[0]  # closer than the free range
            if near.size == 0:
                return None
            si, pi = near // n_pts, near % n_pts
            dx, dy, rho2 = dx.ravel()[near], dy.ravel()[near], rho2.ravel()[near]
        else:
            near = (rho2 < f2[si]).nonzero()[0]
            if near.size == 0:
                return None
            si, pi = si[near], pi[near]
            dx, dy, rho2 = dx[near], dy[near], rho2[near]
        # then the angle: (q − p)·a ≥ ρ cos α
        along = dx * ax[:, 0][si] + dy * ax[:, 1][si]
        inside = along >= self.sensors.cos_a[rows][si] * np.sqrt(rho2) - _CONE_SLACK
        return pi[inside] if np.count_nonzero(inside) else None

    def _add(self, t, rows, pos, ax, rng, ir_hit, echo, min_r, eps) -> None:
        """New points of this update's detections, merged into their sensors' last ones.

        ``echo`` is None when no reading is an echo (``min_r`` and ``eps`` unused then).
        """
        if self._refresh(t, rows, pos, ax, rng, ir_hit, echo, min_r, eps):
            return
        cfg = self.config
        n = cfg.arc_points
        new_xy, new_sigma, new_row, new_slot, new_merge = [], [], [], [], []
        if np.count_nonzero(ir_hit):
            r = rows[ir_hit]
            depth = cfg.ir_depth * self.sensors.max_range[r]
            new_xy.append(pos[ir_hit] + depth[:, None] * ax[ir_hit])
            new_sigma.append(self._ir_sigma[r])
            new_row.append(r)
            new_slot.append(np.zeros(r.size, dtype=np.int64))
            new_merge.append(np.full(r.size, cfg.merge_radius))
        if echo is not None:
            r = rows[echo]
            dist = np.maximum(rng[echo], min_r[echo])  # a blind echo: the arc at r_min
            a = ax[echo]
            perp = np.stack([-a[:, 1], a[:, 0]], axis=-1)
            c, s = self._arc_cos[r], self._arc_sin[r]  # (e, n)
            e = c[:, :, None] * a[:, None, :] + s[:, :, None] * perp[:, None, :]  # e(φ_j)
            xy = pos[echo][:, None, :] + dist[:, None, None] * e  # on the arc A(r)
            sig = dist * np.hypot(eps[echo], self._arc_half_gap[r])
            merge = np.maximum(cfg.merge_radius, cfg.range_margin * eps[echo] * dist)
            new_xy.append(xy.reshape(-1, 2))
            new_sigma.append(np.repeat(sig, n))
            new_row.append(np.repeat(r, n))
            new_slot.append(np.tile(np.arange(n, dtype=np.int64), r.size))
            new_merge.append(np.repeat(merge, n))
        xy = np.concatenate(new_xy)
        sigma, row = np.concatenate(new_sigma), np.concatenate(new_row)
        slot, merge = np.concatenate(new_slot), np.concatenate(new_merge)
        # Refresh the sensor's last point where the new one is within the merge radius.
        last = self._slot[row, slot]
        found = last >= 0
        if np.count_nonzero(found):
            j = last[found]
            dd = self._xy[j] - xy[found]
            near = np.hypot(dd[:, 0], dd[:, 1]) <= merge[found]
            found[found.nonzero()[0][~near]] = False
        if np.count_nonzero(found):  # refreshed where it is: a sliding sensor leaves no trail
            j = last[found]
            self._own()
            self._seen[j] = t
            self._conf[j] = 1.0
        fresh = ~found
        m = int(fresh.sum())
        if m:
            ids = np.arange(self._next_id, self._next_id + m, dtype=np.int64)
            self._next_id += m
            self._slot[row[fresh], slot[fresh]] = self._id.size + np.arange(m)
            added = xy[fresh]
            self._xy = np.concatenate([self._xy, added])
            self._seen = np.concatenate([self._seen, np.full(m, t)])
            self._conf = np.concatenate([self._conf, np.ones(m)])
            self._sigma = np.concatenate([self._sigma, sigma[fresh]])
            self._src = np.concatenate([self._src, row[fresh]])
            self._id = np.concatenate([self._id, ids])
            self._sorted = None
            self._oldest = min(self._oldest, t)
            self._lower_clearances(self._id.size - m + np.arange(m))

    def _refresh(self, t, rows, pos, ax, rng, ir_hit, echo, min_r, eps) -> bool:
        """The common case of :meth:`_add`, on floats: when each new point (at most
        ``_FEW_REFRESHES``) lies within the merge radius of its sensor's last point, refresh
        those points and return True; else change nothing and return False (the vectorised
        merge then does it all). The points and radii are the same sums as there."""
        if self._id.size == 0:
            return False
        hit = ir_hit.nonzero()[0]
        if echo is None and hit.size > _FEW_IN_PYTHON:  # many detections: as arrays
            i = self._slot[rows[hit], 0]
            if np.count_nonzero(i < 0):
                return False
            q = pos[hit] + self._ir_depth_m[rows[hit]][:, None] * ax[hit]
            dd = self._xy[i] - q
            if np.count_nonzero(np.hypot(dd[:, 0], dd[:, 1]) <= self.config.merge_radius) < i.size:
                return False
            self._own()
            self._seen[i] = t
            self._conf[i] = 1.0
            return True
        hit = hit.tolist()
        arcs = [] if echo is None else echo.nonzero()[0].tolist()
        cfg = self.config
        if len(hit) + cfg.arc_points * len(arcs) > _FEW_REFRESHES:
            return False
        slot, xy, rows_f = self._slot, self._xy, rows.tolist()
        idx = []  # the points to refresh
        for j in hit:
            r = rows_f[j]
            i = slot[r, 0]
            if i < 0:
                return False
            (px, py), (a_x, a_y) = pos[j].tolist(), ax[j].tolist()
            depth = self._ir_depth_f[r]
            x_old, y_old = xy[i].tolist()
            if not _within(x_old - (px + depth * a_x), y_old - (py + depth * a_y),
                           cfg.merge_radius):  # fmt: skip
                return False
            idx.append(i)
        for j in arcs:
            r = rows_f[j]
            (px, py), (a_x, a_y) = pos[j].tolist(), ax[j].tolist()
            dist = max(float(rng[j]), float(min_r[j]))
            rho_m = max(cfg.merge_radius, cfg.range_margin * float(eps[j]) * dist)
            for n, (c, s) in enumerate(self._arc_cs[r]):
                i = slot[r, n]
                if i < 0:
                    return False
                e_x, e_y = c * a_x + s * -a_y, c * a_y + s * a_x  # e(φ_n)
                x_old, y_old = xy[i].tolist()
                if not _within(x_old - (px + dist * e_x), y_old - (py + dist * e_y), rho_m):
                    return False
                idx.append(i)
        self._own()
        self._seen[idx] = t
        self._conf[idx] = 1.0
        return True

    # -- what each sensor row may see: the culling ------------------------------------------
    def _triage(self, rows, pos, ax, free):
        """Which readings need which free-sector test, from what their rows remember.

        Row k keeps a position P_k, up to ``_MAX_CANDIDATES`` points near it (its candidates
        C_k), a clearance D_k: every point held but those of C_k is at least D_k from P_k,
        and E_k ≤ D_k: every point is at least E_k from P_k (set by the row's last exact
        test, :meth:`_pairs`; lowered by every point added since; still true when points
        go). By the triangle inequality, with s = |p − P_k| + ρ_free: when s < E_k no point
        lies within the free range ρ_free of p, the reading's free sector is empty; when
        s < D_k only those of C_k may: the sector needs testing against C_k only.

        The candidates themselves are tested only when the cone may have reached one: at
        its last test against them (at the pose Q_k, B_k) every candidate was at least G_k
        from the sector C(Q_k, B_k, α, ρ_max), and every point of the sector now,
        C(p, a, α, ρ_free) with ρ_free ≤ ρ_max, lies within |p − Q_k| + ρ_max |a − B_k| of
        a point of that one (p + ρ e_a(φ) against Q_k + ρ e_B(φ): the same offset turned).
        While that is less than G_k no candidate is in the sector (a point added as a
        candidate since sets G_k to −inf).

        Parameters
        ----------
        rows : ndarray of int, shape (k,)
            The readings' layout rows.
        pos : ndarray, shape (k, 2)
            Their positions (m).
        ax : ndarray, shape (k, 2)
            Their unit axes.
        free : ndarray, shape (k,)
            Their free ranges (m; 0: no free sector).

        Returns
        -------
        None when no reading needs a test; else ``(few, full)``, int arrays of reading
        indices: ``few`` to test against their candidates only, ``full`` against every
        point.
        """
        d = pos - self._ref[rows]
        span = np.hypot(d[:, 0], d[:, 1]) + free
        # E_k: the nearest point at all (a candidate's distance, or D_k if none)
        need = (span >= self._quick[rows]).nonzero()[0]
        if need.size == 0:
            return None
        if need.size <= _FEW_IN_PYTHON:  # on floats: fewer numpy calls
            few, full = [], []
            for j in need.tolist():
                f = float(free[j])
                if f <= 0.0:  # a detection or a blind echo frees nothing
                    continue
                r = int(rows[j])
                if span[j] >= self._clearance[r]:
                    full.append(j)
                    continue
                r_max = self._r_max_f[r]
                (qx, qy), (bx, by) = self._cand_p[r].tolist(), self._cand_a[r].tolist()
                (px, py), (a_x, a_y) = pos[j].tolist(), ax[j].tolist()
                reach = math.hypot(px - qx, py - qy) + r_max * math.hypot(a_x - bx, a_y - by)
                if f > r_max or reach >= self._cand_g[r]:
                    few.append(j)
            if not few and not full:
                return None
            return np.array(few, dtype=np.int64), np.array(full, dtype=np.int64)
        need = need[free[need] > 0.0]
        r = rows[need]
        moved = span[need] >= self._clearance[r]
        few, full = need[~moved], need[moved]
        if few.size:  # and of those, the ones whose cone may have reached a candidate
            r = r[~moved]
            dq, da = pos[few] - self._cand_p[r], ax[few] - self._cand_a[r]
            r_max = self.sensors.max_range[r]
            reach = np.hypot(dq[:, 0], dq[:, 1]) + r_max * np.hypot(da[:, 0], da[:, 1])
            few = few[(reach >= self._cand_g[r]) | (free[few] > r_max)]
        if few.size == 0 and full.size == 0:
            return None
        return few, full

    def _pairs(self, xy, rows, pos, radius, distances: bool):
        """The (reading, point) pairs to test exactly: a superset of the pairs closer than
        ``radius``; when ``rows`` (the readings' layout rows) is given, ``xy`` must be every
        point held and the rows' P_k, C_k and D_k (:meth:`_triage`) are set from the same
        distances.

        Parameters
        ----------
        xy : ndarray, shape (M, 2)
            The points (m): every point held, or a subset (then ``rows`` is None).
        rows : ndarray of int, shape (k,), or None
        pos : ndarray, shape (k, 2)
            The readings' positions (m).
        radius : ndarray, shape (k,)
            Their test radii (m).
        distances : bool
            Also return ρ² per pair.

        Returns
        -------
        si, pi, dx, dy, rho2
            ``si`` None: ``dx``, ``dy``, ``rho2`` (m, m, m²) are (k, M) arrays over every
            pair; else 1-D arrays over the pairs, reading ``si[j]`` with point ``pi[j]``
            (grouped by reading). ``rho2`` is None unless asked for or needed.
        """
        x, y = xy[:, 0], xy[:, 1]
        k, n_pts = pos.shape[0], x.size
        if rows is not None:
            # a row remembers the points within _CLEARANCE_PAD beyond the largest radius it
            # was asked for: it may move about that far before it needs a full test again
            grown = np.maximum(self._query_r[rows], radius)
            self._query_r[rows] = grown
            reach = grown + _CLEARANCE_PAD
        else:
            reach = radius
        want = distances or rows is not None
        if k * n_pts <= _DENSE_PAIRS:  # every pair, as (k, M) arrays
            dx = x[None, :] - pos[:, 0:1]
            dy = y[None, :] - pos[:, 1:2]
            rho2 = dx * dx + dy * dy if want else None
            if rows is not None:
                near = rho2 < (reach * reach)[:, None]
                far2 = np.where(near, np.inf, rho2).min(axis=1)  # the nearest of the rest
                r_i, p_i = np.nonzero(near)
                self._remember(rows, pos, np.sqrt(far2), r_i, p_i, rho2[near])
            return None, None, dx, dy, rho2
        slabs = self._slabs() if xy is self._xy else None
        si, pi = _near_pairs(xy, pos, reach, slabs)
        dx, dy = x[pi] - pos[:, 0][si], y[pi] - pos[:, 1][si]  # 1-D gathers (faster)
        rho2 = dx * dx + dy * dy if want else None
        if rows is not None:
            near = rho2 < (reach * reach)[si]
            # outside the slab |coordinate − own| ≤ reach every point is farther than reach
            self._remember(rows, pos, reach, si[near], pi[near], rho2[near])
        return si, pi, dx, dy, rho2

    def _remember(self, rows, pos, beyond, r_i, p_i, rho2) -> None:
        """Set P_k, C_k and D_k of ``rows`` (k,) after an exact look at every point.

        ``beyond`` (k,) m: every point not among the pairs (r_i, p_i) (reading index,
        point index; ρ² (m²) of each) is at least this far from its reading. A row with
        more than ``_MAX_CANDIDATES`` = C near points keeps the C nearest, and the distance
        of the next as D_k.
        """
        self._ref[rows] = pos
        self._cand_g[rows] = -np.inf  # new candidates: test them next time
        many, nearest2, cut2 = self._near.store(self, rows, r_i, p_i, rho2)
        nearest = np.sqrt(nearest2)
        clear = np.where(many, np.sqrt(cut2), beyond)
        self._clearance[rows] = clear * (1.0 - _CLEARANCE_SHRINK)
        self._quick[rows] = np.minimum(nearest, clear) * (1.0 - _CLEARANCE_SHRINK)

    def _lower_clearances(self, added: np.ndarray) -> None:
        """Take the new points (indices ``added`` (m',)) into every row's E_k, and into C_k
        where nearer than D_k (or D_k down to their distance, where C_k is full)."""
        q = self._xy[added]
        dx = self._ref[:, 0:1] - q[None, :, 0]
        dy = self._ref[:, 1:2] - q[None, :, 1]
        low = np.hypot(dx, dy) * (1.0 - _CLEARANCE_SHRINK)  # (K, m')
        np.minimum(self._quick, low.min(axis=1), out=self._quick)
        taken = _take_near(self._near, self, self._clearance, low, added)
        if taken is not None:
            self._cand_g[taken] = -np.inf  # new candidates: test them next time

    def _held(self, point_id: int, index: int) -> bool:
        """:meth:`_holds` of one point."""
        ids = self._id
        if index < ids.size and ids[index] == point_id:
            return True
        i = int(ids.searchsorted(point_id))
        return i < ids.size and ids[i] == point_id

    def _holds(self, ids, idx) -> np.ndarray:
        """(n,) bool: whether the points of these ids, at indices ``idx`` when last seen
        there, are still held (ids are kept in increasing order)."""
        ids_now, size = self._id, self._id.size
        if size == 0:
            return np.zeros(ids.shape, dtype=bool)
        held = ids_now[np.minimum(idx, size - 1)] == ids
        if np.count_nonzero(held) < held.size:
            moved = (~held).nonzero()[0]
            i = np.minimum(ids_now.searchsorted(ids[moved]), size - 1)
            held[moved] = ids_now[i] == ids[moved]
        return held

    def _current(self, ids, idx) -> np.ndarray:
        """(n,) int: the index now of each point of these ids (at indices ``idx`` when last
        seen there), −1 where it is no longer held (ids are kept in increasing order)."""
        ids_now, size = self._id, self._id.size
        if size == 0:
            return np.full(ids.shape, -1, dtype=np.int64)
        idx = np.minimum(idx, size - 1)
        moved = ids_now[idx] != ids
        if np.count_nonzero(moved):
            idx = idx.copy()
            where = np.minimum(ids_now.searchsorted(ids[moved]), size - 1)
            idx[moved] = np.where(ids_now[where] == ids[moved], where, -1)
        return idx

    def _slabs(self):
        """The points sorted for :func:`_near_pairs`, kept while they do not change."""
        if self._sorted is None:
            self._sorted = _sort_points(self._xy)
        return self._sorted

    def _keep(self, mask: np.ndarray) -> None:
        # dropping points keeps every clearance valid (the nearest point can only be farther)
        self._sorted = None
        remap = np.where(mask, np.cumsum(mask) - 1, -1)  # old index -> new index (−1: gone)
        made = self._slot >= 0
        self._slot[made] = remap[self._slot[made]]
        self._xy, self._seen = self._xy[mask], self._seen[mask]
        self._conf, self._sigma = self._conf[mask], self._sigma[mask]
        self._lent = False  # new arrays
        self._src, self._id = self._src[mask], self._id[mask]

    # -- the station query ----------------------------------------------------------------
    def station_hits(self, positions, axes, reach, half_length, min_weight: float = 0.0):
        """Which stations have a mapped point in front of them (module docstring, S_k).

        Parameters
        ----------
        positions : array_like, shape (k, 2)
            Station positions p_k (m, base frame).
        axes : array_like, shape (k, 2)
            Unit axes a_k (the direction a detection there pushes away from).
        reach : array_like, shape (k,)
            ℓ_k (m, ≥ 0): how far in front of the station a point counts.
        half_length : array_like, shape (k,)
            h_k (m, ≥ 0): half the rectangle's width, along the arm.
        min_weight : float
            Only points with w_i ≥ this count (in [0, 1]; default 0: every point held).

        Returns
        -------
        ndarray of bool, shape (k,)
        """
        pos = finite_array("positions", positions, (None, 2))
        k = pos.shape[0]
        ax = finite_array("axes", axes, (k, 2))
        if k and np.max(np.abs(np.hypot(ax[:, 0], ax[:, 1]) - 1.0)) > _AXIS_TOLERANCE:
            raise ValueError("Expected `axes` to be unit vectors")
        reach = finite_array("reach", reach, (k,))
        half = finite_array("half_length", half_length, (k,))
        if np.any(reach < 0.0) or np.any(half < 0.0):
            raise ValueError("Expected `reach` and `half_length` to be >= 0 m")
        w_min = Bounds(0.0, 1.0).check("min_weight", min_weight)
        return self._station_hits(pos, ax, reach, half, w_min)

    def _station_hits(self, pos, ax, reach, half, w_min=0.0) -> np.ndarray:
        """:meth:`station_hits` on checked arrays."""
        k = pos.shape[0]
        if self._id.size == 0 or k == 0:
            return np.zeros(k, dtype=bool)
        xy = self._xy if w_min <= 0.0 else self._xy[self._weights() >= w_min]
        if xy.shape[0] == 0:
            return np.zeros(k, dtype=bool)
        # S_k lies in the disc of radius √(ℓ_k² + h_k²) about p_k
        si, _, _, _, inside = self._rect_pairs(xy, pos, ax, reach, half, np.hypot(reach, half))
        return _any_per_reading(si, inside, k)

    def _rect_pairs(self, xy, pos, ax, reach, half, search):
        """The rectangles S_k (module docstring) against the points within ``search``
        ((k,) m) of each station, at least: ``(si, pi, along, across, inside)`` with
        ``along`` = (q − p)·a and ``across`` = (q − p)·a⊥ (m), over the pairs of
        :meth:`_pairs` (``si`` None: (k, M) arrays)."""
        si, pi, dx, dy, _ = self._pairs(xy, None, pos, search, False)
        if si is None:  # (k, M) arrays
            ax_x, ax_y = ax[:, 0:1], ax[:, 1:2]
            ell, h = reach[:, None], half[:, None]
        else:
            ax_x, ax_y = ax[:, 0][si], ax[:, 1][si]
            ell, h = reach[si], half[si]
        along = dx * ax_x + dy * ax_y
        across = dy * ax_x - dx * ax_y
        inside = (along >= 0.0) & (along <= ell) & (np.abs(across) <= h)
        return si, pi, along, across, inside


class StationWatch:
    """The station query of one fixed set of stations, asked every cycle at their poses.

    :meth:`hits` answers as :meth:`ObstacleMap.station_hits` with every point counting
    (the same booleans), but tests a station against every point only when it or the points
    near it moved enough to change the answer.

    Station j remembers the pose it was last tested at against every point (P_j, A_j), up
    to ``_MAX_CANDIDATES`` points within ``_CLEARANCE_PAD`` of its rectangle S_j(P_j, A_j)
    there (its candidates C_j), a distance D_j that every other point keeps from that
    rectangle and E_j ≤ D_j that every point keeps (0: one is inside); a point added since
    lowers both to its own distance. At a pose (p, a) every point p + λa + μa⊥ of S_j(p, a)
    lies within

    .. math::

        |p − P_j| + R_j\\,|a − A_j|, \\qquad R_j = \\sqrt{ℓ_j^2 + h_j^2},

    of the point P_j + λA_j + μA_j⊥ of S_j(P_j, A_j) (the offset (λ, μ) turns by the angle
    between a and A_j). While that bound is less than E_j no point can be in S_j(p, a); while
    it is less than D_j no point but those of C_j: C_j alone is tested, with the same sums.

    Parameters
    ----------
    obstacle_map : ObstacleMap
        The map whose points are asked about.
    reach : array_like, shape (k,)
        ℓ_j (m, ≥ 0).
    half_length : array_like, shape (k,)
        h_j (m, ≥ 0).
    """

    def __init__(self, obstacle_map: ObstacleMap, reach, half_length):
        if not isinstance(obstacle_map, ObstacleMap):
            raise ValueError(f"Expected `obstacle_map` to be an ObstacleMap, got "
                             f"{type(obstacle_map).__name__}")  # fmt: skip
        reach = finite_array("reach", reach, (None,))
        k = reach.size
        half = finite_array("half_length", half_length, (k,))
        if np.any(reach < 0.0) or np.any(half < 0.0):
            raise ValueError("Expected `reach` and `half_length` to be >= 0 m")
        self.map = obstacle_map
        self._reach, self._half = reach.copy(), half.copy()
        self._reach_f, self._half_f = reach.tolist(), half.tolist()
        self._radius = np.hypot(reach, half)
        # rounding, and axes off unit length by up to _AXIS_TOLERANCE, shift S_j this much
        self._margin = 1e-12 + 4.0 * _AXIS_TOLERANCE * (self._radius + _CLEARANCE_PAD)
        self._ref_p = np.zeros((k, 2))
        self._ref_a = np.zeros((k, 2))
        self._clearance = np.full(k, -np.inf)  # D_j (m); −inf: never tested
        self._quick = np.full(k, -np.inf)  # E_j ≤ D_j: no point at all is nearer S_j (m)
        self._near = _NearPoints(k)
        self._next_id = obstacle_map._next_id  # points of this id or later are new here

    def __len__(self) -> int:
        return self._reach.size

    def hits(self, positions, axes) -> np.ndarray:
        """Which stations have a point of the map in their rectangle S_j at these poses.

        Parameters
        ----------
        positions : array_like, shape (k, 2)
            Station positions p_j (m, base frame).
        axes : array_like, shape (k, 2)
            Unit axes a_j.

        Returns
        -------
        ndarray of bool, shape (k,)
        """
        k = len(self)
        pos = finite_array("positions", positions, (k, 2))
        ax = finite_array("axes", axes, (k, 2))
        if k and np.max(np.abs(np.hypot(ax[:, 0], ax[:, 1]) - 1.0)) > _AXIS_TOLERANCE:
            raise ValueError("Expected `axes` to be unit vectors")
        hits = self._hits(pos, ax)
        return np.zeros(k, dtype=bool) if hits is None else hits

    def _hits(self, pos, ax) -> np.ndarray | None:
        """:meth:`hits` on checked arrays; None where no station is hit."""
        m = self.map
        if m._id.size == 0 or pos.shape[0] == 0:
            return None
        if m._next_id != self._next_id:
            self._lower(m)
        dp, da = pos - self._ref_p, ax - self._ref_a
        span = np.hypot(dp[:, 0], dp[:, 1]) + self._radius * np.hypot(da[:, 0], da[:, 1])
        need = (span >= self._quick).nonzero()[0]
        if need.size == 0:
            return None
        hits = np.zeros(pos.shape[0], dtype=bool)
        if need.size <= _FEW_IN_PYTHON:  # on floats: fewer numpy calls
            full, hit = [], False
            for j in need.tolist():
                if span[j] >= self._clearance[j]:
                    full.append(j)
                elif self._candidate_inside(j, pos[j], ax[j]):  # only C_j can be in S_j
                    hits[j] = hit = True
            if not full:
                return hits if hit else None
            full = np.array(full, dtype=np.int64)
        else:
            moved = span[need] >= self._clearance[need]
            few, full = need[~moved], need[moved]
            if few.size:  # only their candidates can be in S_j
                hits[few] = self._candidates_inside(few, pos[few], ax[few])
        if full.size:
            self._test(full, pos, ax, hits)
        return hits if np.count_nonzero(hits) else None

    def _candidate_inside(self, j: int, p, a) -> bool:
        """:meth:`_candidates_inside` of one station, on floats (the same sums)."""
        m = self.map
        xy, ids, idx = self._near.as_lists(j)
        px, py = p.tolist()
        ax_x, ax_y = a.tolist()
        ell, h = self._reach_f[j], self._half_f[j]
        for c, (x, y) in enumerate(xy):
            dx, dy = x - px, y - py
            along = dx * ax_x + dy * ax_y
            if along >= 0.0 and along <= ell:
                if abs(dy * ax_x - dx * ax_y) <= h and m._held(ids[c], idx[c]):  # across
                    return True
        return False

    def _candidates_inside(self, j, p, a) -> np.ndarray:
        """(n,) bool: stations ``j`` with one of their candidates held and in S_j(p, a)."""
        near, m = self._near, self.map
        cxy = near.xy[j, : near.n[j].max()]  # (n, C', 2), NaN where unused (never inside)
        dx = cxy[..., 0] - p[:, 0:1]
        dy = cxy[..., 1] - p[:, 1:2]
        ax_x, ax_y = a[:, 0:1], a[:, 1:2]
        along = dx * ax_x + dy * ax_y
        across = dy * ax_x - dx * ax_y
        inside = (along >= 0.0) & (along <= self._reach[j][:, None])
        inside &= np.abs(across) <= self._half[j][:, None]
        r_in, c_in = np.nonzero(inside)  # (C' ≤ C: the indices are those of near.ids)
        if r_in.size == 0:
            return np.zeros(j.size, dtype=bool)
        held = m._holds(near.ids[j[r_in], c_in], near.idx[j[r_in], c_in])
        out = np.zeros(j.size, dtype=bool)
        out[r_in[held]] = True
        return out

    def _test(self, j, pos, ax, hits) -> None:
        """Stations ``j`` (int (n,)) against every point: their hits, and what they
        remember (P, A, C, D) from the same sums."""
        m = self.map
        p, a, ell, h = pos[j], ax[j], self._reach[j], self._half[j]
        # every point within R + pad of p is a pair (the rest are farther than pad from S)
        si, pi, along, across, inside = m._rect_pairs(m._xy, p, a, ell, h,
                                                      self._radius[j] + _CLEARANCE_PAD)  # fmt: skip
        hits[j] = _any_per_reading(si, inside, j.size)
        if si is not None:
            ell, h = ell[si], h[si]
        else:
            ell, h = ell[:, None], h[:, None]
        out_along = np.maximum(np.maximum(-along, along - ell), 0.0)
        out_across = np.maximum(np.abs(across) - h, 0.0)
        dist = np.hypot(out_along, out_across)  # from the point to S (m)
        near = dist <= _CLEARANCE_PAD
        if si is None:
            beyond = np.sqrt(np.where(near, np.inf, dist * dist).min(axis=1))
            r_i, p_i = np.nonzero(near)
        else:
            beyond = np.full(j.size, _CLEARANCE_PAD)
            r_i, p_i = si[near], pi[near]
        self._ref_p[j], self._ref_a[j] = p, a
        many, nearest, cut = self._near.store(m, j, r_i, p_i, dist[near])  # inside first
        clear = np.where(many, cut, beyond)
        margin = self._margin[j]
        self._clearance[j] = clear * (1.0 - _CLEARANCE_SHRINK) - margin
        self._quick[j] = np.minimum(nearest, clear) * (1.0 - _CLEARANCE_SHRINK) - margin

    def _lower(self, m: ObstacleMap) -> None:
        """Take the points added since into every station's E_j, and into C_j where nearer
        S_j(P_j, A_j) than D_j (or D_j down to their distance, where C_j is full)."""
        start = int(m._id.searchsorted(self._next_id))  # ids grow: the new points are last
        self._next_id = m._next_id
        new = m._xy[start:]
        if new.shape[0] == 0:
            return
        dx = new[None, :, 0] - self._ref_p[:, 0:1]
        dy = new[None, :, 1] - self._ref_p[:, 1:2]
        ax_x, ax_y = self._ref_a[:, 0:1], self._ref_a[:, 1:2]
        along = dx * ax_x + dy * ax_y
        across = dy * ax_x - dx * ax_y
        out_along = np.maximum(np.maximum(-along, along - self._reach[:, None]), 0.0)
        out_across = np.maximum(np.abs(across) - self._half[:, None], 0.0)
        dist = np.hypot(out_along, out_across)  # (k, m'), from S_j(P_j, A_j)
        low = dist * (1.0 - _CLEARANCE_SHRINK) - self._margin[:, None]
        np.minimum(self._quick, low.min(axis=1), out=self._quick)
        _take_near(self._near, m, self._clearance, low, start + np.arange(new.shape[0]))


def _take_near(near: _NearPoints, m: ObstacleMap, clearance, low, added) -> None:
    """New points (indices ``added`` (m',) in ``m``) at lower-bound distances ``low``
    (K, m') from K rows: where one is nearer than the row's D (``clearance`` (K,), updated in
    place), it becomes a candidate; where the row's candidates are full, D comes down to
    it instead. Returns the rows that took a candidate (int, may repeat; None: none)."""
    r, c = np.nonzero(low < clearance[:, None])
    if r.size == 0:
        return None
    untaken = near.add(m, r, added[c])
    if np.count_nonzero(untaken):
        np.minimum.at(clearance, r[untaken], low[r[untaken], c[untaken]])
        r = r[~untaken]
    return r


class _NearPoints:
    """The candidates of K rows (sensors or stations): up to ``_MAX_CANDIDATES`` = C points
    each, nearest first.

    Attributes
    ----------
    xy : ndarray, shape (K, C, 2)
        Their positions (m); NaN in the unused places (a NaN fails every test).
    ids, idx : ndarray of int, shape (K, C)
        Their ids, and their indices in the map when stored.
    n : ndarray of int, shape (K,)
        How many each row has.
    """

    def __init__(self, k: int):
        c = _MAX_CANDIDATES
        self.xy = np.full((k, c, 2), np.nan)
        self.ids = np.full((k, c), -1, dtype=np.int64)
        self.idx = np.zeros((k, c), dtype=np.int64)
        self.n = np.zeros(k, dtype=np.int64)
        self._lists: dict[int, tuple[list, list, list]] = {}  # row -> as_lists(row)

    def as_lists(self, row: int) -> tuple[list, list, list]:
        """Row ``row``'s candidates as Python lists ``(xy, ids, idx)`` (the used places:
        (x, y) pairs (m), ids, indices), for the float paths; made once per change of the
        row (the methods below forget the rows they write)."""
        lists = self._lists.get(row)
        if lists is None:
            n = int(self.n[row])
            lists = (self.xy[row, :n].tolist(), self.ids[row, :n].tolist(),
                     self.idx[row, :n].tolist())  # fmt: skip
            self._lists[row] = lists
        return lists

    def _forget(self, rows) -> None:
        """The rows ``rows`` (int array) are about to be written: drop their lists."""
        if self._lists:
            pop = self._lists.pop
            for r in rows.tolist():
                pop(r, None)

    def store(self, m: ObstacleMap, rows, r_i, p_i, key):
        """Replace the candidates of ``rows`` (int (k,), distinct) by the points ``p_i``
        (indices in ``m``) paired with them (``r_i``: indices into ``rows``), smallest
        ``key`` first. A row with more than C keeps the C smallest.

        Returns
        -------
        many : ndarray of bool, shape (k,)
            The rows with more than C.
        smallest : ndarray, shape (k,)
            The smallest ``key`` of each row's pairs (inf: none).
        cut : ndarray, shape (k,)
            Where ``many``: the smallest ``key`` of the pairs not kept (every one not kept
            is at least this); elsewhere inf.
        """
        c = _MAX_CANDIDATES
        counts = np.bincount(r_i, minlength=rows.size)
        many = counts > c
        smallest = np.full(rows.size, np.inf)
        cut = np.full(rows.size, np.inf)
        self._forget(rows)
        self.xy[rows] = np.nan
        self.n[rows] = np.minimum(counts, c)
        if r_i.size:
            order = np.lexsort((key, r_i))  # by row, then nearest first
            r_i, p_i, key = r_i[order], p_i[order], key[order]
            start = np.cumsum(counts) - counts
            some = counts > 0
            smallest[some] = key[start[some]]
            cut[many] = key[start[many] + c]
            rank = np.arange(r_i.size) - start[r_i]
            keep = rank < c
            row, rank, p_i = rows[r_i[keep]], rank[keep], p_i[keep]
            self.xy[row, rank] = m._xy[p_i]
            self.ids[row, rank] = m._id[p_i]
            self.idx[row, rank] = p_i
        return many, smallest, cut

    def add(self, m: ObstacleMap, r, p_i) -> np.ndarray:
        """Append the points ``p_i`` (indices in ``m``) to the candidates of rows ``r``
        (pairs; a row may repeat); a row that would have more than C takes none of its
        pairs. Returns which pairs were not taken, (n,) bool."""
        order = np.argsort(r, kind="stable")
        r_s, p_s = r[order], p_i[order]
        cnt = np.bincount(r_s, minlength=self.n.size)
        fits = self.n + cnt <= _MAX_CANDIDATES
        if not fits.all():  # first forget the candidates the map no longer holds
            self._compact(m, np.flatnonzero(~fits))
            fits = self.n + cnt <= _MAX_CANDIDATES
        take = fits[r_s]
        self._forget(r_s[take])
        rank = self.n[r_s] + np.arange(r_s.size) - (np.cumsum(cnt) - cnt)[r_s]
        row, rank, p_s = r_s[take], rank[take], p_s[take]
        self.xy[row, rank] = m._xy[p_s]
        self.ids[row, rank] = m._id[p_s]
        self.idx[row, rank] = p_s
        self.n[fits] += cnt[fits]
        untaken = np.zeros(r.size, dtype=bool)
        untaken[order[~take]] = True
        return untaken

    def _compact(self, m: ObstacleMap, rows) -> None:
        """Drop from the candidates of ``rows`` (int (R,)) the points ``m`` no longer
        holds, keeping the others in order (with their indices now)."""
        c = _MAX_CANDIDATES
        self._forget(rows)
        n = self.n[rows]
        used = np.arange(c)[None, :] < n[:, None]  # (R, C)
        now = np.full((rows.size, c), -1, dtype=np.int64)
        now[used] = m._current(self.ids[rows][used], self.idx[rows][used])
        held = now >= 0
        order = np.argsort(~held, axis=1, kind="stable")  # the held first, in order
        kept = held.sum(axis=1)
        place = np.arange(c)[None, :] < kept[:, None]
        xy = np.take_along_axis(self.xy[rows], order[..., None], axis=1)
        xy[~place] = np.nan
        self.xy[rows] = xy
        self.ids[rows] = np.take_along_axis(self.ids[rows], order, axis=1)
        self.idx[rows] = np.take_along_axis(now, order, axis=1)
        self.n[rows] = kept


def _cones_inside(cxy, p, a, cos_a, sin_a, free, r_max):
    """The (reading, candidate) pairs with the candidate in the reading's free sector
    C(p, a, α, free), and how far every candidate is from the sector C(p, a, α, r_max).

    ``cxy`` (n, C, 2) m (NaN: none); ``p`` (n, 2) m; ``a`` (n, 2) unit axes; ``cos_a``,
    ``sin_a``, ``free`` and ``r_max`` (n,): the sums of the full test, and ρ_max (m).

    Returns
    -------
    r_in, c_in : ndarray of int, shape (P,)
        The pairs, indices into ``cxy``'s first two axes.
    gap : ndarray, shape (n,)
        Per reading, a lower bound of the distance (m) of its candidates from
        C(p, a, α, r_max) (:func:`_cone_inside`; NaN: none).
    """
    dx = cxy[..., 0] - p[:, 0:1]
    dy = cxy[..., 1] - p[:, 1:2]
    rho2 = dx * dx + dy * dy
    ax_x, ax_y = a[:, 0:1], a[:, 1:2]
    along = dx * ax_x + dy * ax_y
    rho = np.sqrt(rho2)
    inside = (rho2 < (free * free)[:, None]) & (along >= cos_a[:, None] * rho - _CONE_SLACK)
    r_in, c_in = np.nonzero(inside)
    # a lower bound of each one's distance from C(p, a, α, ρ_max) (:func:`_cone_inside`)
    beside = np.abs(dy * ax_x - dx * ax_y) * cos_a[:, None] - along * sin_a[:, None]
    gap = np.fmax(beside, rho - r_max[:, None])
    return r_in, c_in, np.fmin.reduce(gap, axis=1)  # NaN (an unused place) ignored


def _cone_inside(cands, p, a, cos_a, sin_a, free, r_max) -> tuple[list[int], float]:
    """:func:`_cones_inside` of one reading, on floats: ``cands`` a list of (x, y); the
    places in it of those in the sector, and the gap.

    The gap: a point q at ``along`` = (q − p)·a, ``across`` = |(q − p)·a⊥|, ρ = |q − p| is
    at least max(across cos α − along sin α, ρ − ρ_max) from the sector C(p, a, α, ρ_max):
    the first is its distance beyond the line of the sector's nearer edge (the sector lies
    on the other side), the second beyond the disc of radius ρ_max."""
    px, py = p.tolist()
    ax_x, ax_y = a.tolist()
    ca, sa, f, r_m = float(cos_a), float(sin_a), float(free), float(r_max)
    f2 = f * f
    out, gap = [], math.inf
    for c, (x, y) in enumerate(cands):
        dx, dy = x - px, y - py
        rho2 = dx * dx + dy * dy
        along = dx * ax_x + dy * ax_y
        rho = math.sqrt(rho2)
        if rho2 < f2 and along >= ca * rho - _CONE_SLACK:
            out.append(c)
        gap = min(gap, max(abs(dy * ax_x - dx * ax_y) * ca - along * sa, rho - r_m))
    return out, gap


def _weights(t: float, decay_s: float, seen: np.ndarray, conf: np.ndarray) -> np.ndarray:
    """w_i(t) = c_i max(0, 1 − (t − t_i)/τ) (module docstring), shape (M,)."""
    return conf * np.maximum(0.0, 1.0 - (t - seen) / decay_s)


def table_of(parts: tuple) -> np.ndarray:
    """The table (M, 3) of x (m), y (m), weight per point from the parts
    :meth:`ObstacleMap.table_parts` handed out (the same values :meth:`ObstacleMap.table`
    gave then)."""
    t, decay_s, xy, seen, conf = parts
    out = np.empty((xy.shape[0], 3))
    out[:, :2] = xy
    out[:, 2] = _weights(t, decay_s, seen, conf)
    return out


def _any_per_reading(si, inside, k: int) -> np.ndarray:
    """(k,) bool: readings with a pair ``inside`` (``si`` None: ``inside`` is (k, M))."""
    if si is None:
        return inside.any(axis=1)
    found = np.zeros(k, dtype=bool)
    found[si[inside]] = True
    return found


def _within(dx: float, dy: float, radius: float) -> bool:
    """``np.hypot(dx, dy) <= radius``, the vectorised merge test, mostly without numpy: the
    squares decide where they are clear of the boundary by far more than rounding."""
    d2, r2 = dx * dx + dy * dy, radius * radius
    if d2 < r2 * (1.0 - 1e-9):
        return True
    if d2 > r2 * (1.0 + 1e-9):
        return False
    return bool(np.hypot(dx, dy) <= radius)


def _sort_points(xy: np.ndarray):
    """(axis, order, sorted coordinate): the points (M, 2) sorted along the coordinate in
    which they spread most."""
    axis = int(np.ptp(xy[:, 1]) > np.ptp(xy[:, 0]))
    coord = xy[:, axis]
    order = np.argsort(coord, kind="stable")
    return axis, order, coord[order]


def _near_pairs(xy: np.ndarray, centers: np.ndarray, radii: np.ndarray, slabs=None):
    """Candidate (center, point) pairs: every pair closer than the center's radius is among
    them (a superset; callers test exactly).

    The points are sorted along the coordinate in which they spread most; each center takes
    the slab |coordinate − its own| ≤ radius (two binary searches). For points along an arm
    and short-range sensors that is a few percent of all k·M pairs. (Callers test every
    pair directly, as (k, M) arrays, up to ``_DENSE_PAIRS`` pairs.)

    Parameters
    ----------
    xy : ndarray, shape (M, 2)
    centers : ndarray, shape (k, 2)
    radii : ndarray, shape (k,)
    slabs : tuple, optional
        :func:`_sort_points` of ``xy`` if already known.

    Returns
    -------
    center_index, point_index : ndarray of int, shape (P,) each
        The pairs, grouped by center in increasing order.
    """
    axis, order, sorted_c = _sort_points(xy) if slabs is None else slabs
    c = centers[:, axis]
    lo = np.searchsorted(sorted_c, c - radii, side="left")
    hi = np.searchsorted(sorted_c, c + radii, side="right")
    counts = hi - lo
    total = int(counts.sum())
    if total == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    center_index = np.repeat(np.arange(centers.shape[0]), counts)
    start = np.cumsum(counts) - counts
    rank = np.arange(total) - np.repeat(start - lo, counts)
    return center_index, order[rank]
