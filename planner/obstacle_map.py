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

Shapes and units: positions (k, 2) and points (M, 2) in m, base frame (x, y); axes unit
vectors; times in s; weights dimensionless.
"""

from __future__ import annotations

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
        # Per sensor and arc index: the id of the point it made last (−1: none).
        self._slot = np.full((k, n), -1, dtype=np.int64)
        self._next_id = 0
        self._xy = np.zeros((0, 2))
        self._sorted = None  # (axis, order, sorted coordinate) of _xy, see _slabs
        self._seen = np.zeros(0)
        self._conf = np.zeros(0)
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
        out = np.empty((self._id.size, 3))
        out[:, :2] = self._xy
        out[:, 2] = self._weights()
        return out

    def clear(self) -> None:
        """Forget every point."""
        self._keep(np.zeros(self._id.size, dtype=bool))
        self._slot.fill(-1)

    def _weights(self) -> np.ndarray:
        age = self._t - self._seen
        return self._conf * np.maximum(0.0, 1.0 - age / self.config.decay_s)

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
        # 1. Forget what is too old (and what free readings cleared before).
        if self._id.size:
            alive = (t - self._seen < cfg.decay_s) & (self._conf >= cfg.drop_below)
            if not alive.all():
                self._keep(alive)
        if rows.size == 0:
            return
        us = sensors.us[rows]
        min_r, max_r = sensors.min_range[rows], sensors.max_range[rows]
        eps = sensors.accuracy[rows]
        echo = us & np.isfinite(rng)
        blind = echo & (rng <= min_r)
        ir_hit = ~us & det
        # 2. Free space: a silent IR or a no-echo frees its cone to its range, an echo at r
        # frees it closer than r (1 − κ ε); a detection or a blind echo frees nothing.
        free = np.where(us, np.where(echo, rng * (1.0 - cfg.range_margin * eps), max_r),
                        np.where(det, 0.0, max_r))  # fmt: skip
        free = np.where(blind, 0.0, free)
        if self._id.size:
            self._clear_free(pos, ax, sensors.cos_a[rows], free)
        # 3. New evidence: echo arcs and IR detection points.
        if ir_hit.any() or echo.any():
            self._add(t, rows, pos, ax, rng, ir_hit, echo, min_r, eps)
        # 4. The size bound: the lowest weights (oldest, least confident) go first.
        if self._id.size > cfg.max_points:
            w = self._weights()
            order = np.lexsort((self._seen, w))  # ascending weight, then older first
            keep = np.zeros(self._id.size, dtype=bool)
            keep[order[-cfg.max_points :]] = True
            self._keep(keep)

    def _clear_free(self, pos, ax, cos_a, free) -> None:
        """c_i ← γ^{m_i} c_i, m_i the free sectors containing point i; drop c_i < c_min."""
        use = free > 0.0
        if not use.any():
            return
        p, a, ca, f = pos[use], ax[use], cos_a[use], free[use]
        x, y = self._xy[:, 0], self._xy[:, 1]
        k, n_pts = p.shape[0], x.size
        if k * n_pts <= _DENSE_PAIRS:  # every pair, as (k, M) arrays, flattened
            dx = (x[None, :] - p[:, 0:1]).ravel()
            dy = (y[None, :] - p[:, 1:2]).ravel()
            si, pi = None, None
            f2 = np.repeat(f * f, n_pts)
        else:  # the pairs of the slabs; 1-D gathers (a row gather of (M, 2) is slower)
            si, pi = _near_pairs(self._xy, p, f, self._slabs())
            dx, dy = x[pi] - p[:, 0][si], y[pi] - p[:, 1][si]
            f2 = (f * f)[si]
        rho2 = dx * dx + dy * dy
        near = np.flatnonzero(rho2 < f2)  # closer than the free range; then the angle
        if near.size == 0:
            return
        if si is None:
            si, pi = near // n_pts, near % n_pts
        else:
            si, pi = si[near], pi[near]
        along = dx[near] * a[:, 0][si] + dy[near] * a[:, 1][si]
        inside = along >= ca[si] * np.sqrt(rho2[near]) - _CONE_SLACK
        if not inside.any():
            return
        m = np.bincount(pi[inside], minlength=n_pts)
        hit = m > 0
        self._conf[hit] *= self.config.clear_factor ** m[hit]
        keep = self._conf >= self.config.drop_below
        if not keep.all():
            self._keep(keep)

    def _add(self, t, rows, pos, ax, rng, ir_hit, echo, min_r, eps) -> None:
        """New points of this update's detections, merged into their sensors' last ones."""
        cfg = self.config
        n = cfg.arc_points
        new_xy, new_sigma, new_row, new_slot, new_merge = [], [], [], [], []
        if ir_hit.any():
            r = rows[ir_hit]
            depth = cfg.ir_depth * self.sensors.max_range[r]
            new_xy.append(pos[ir_hit] + depth[:, None] * ax[ir_hit])
            new_sigma.append(self._ir_sigma[r])
            new_row.append(r)
            new_slot.append(np.zeros(r.size, dtype=np.int64))
            new_merge.append(np.full(r.size, cfg.merge_radius))
        if echo.any():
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
        idx = np.searchsorted(self._id, last)  # ids are kept in increasing order
        idx_c = np.minimum(idx, max(self._id.size - 1, 0))
        found = (last >= 0) & (idx < self._id.size)
        if self._id.size:
            found &= self._id[idx_c] == last
        if found.any():
            j = idx_c[found]
            dd = self._xy[j] - xy[found]
            near = np.hypot(dd[:, 0], dd[:, 1]) <= merge[found]
            found[np.flatnonzero(found)[~near]] = False
        if found.any():  # refreshed where it is: a sliding sensor leaves no dragged point
            j = idx_c[found]
            self._seen[j] = t
            self._conf[j] = 1.0
        fresh = ~found
        m = int(fresh.sum())
        if m:
            ids = np.arange(self._next_id, self._next_id + m, dtype=np.int64)
            self._next_id += m
            self._slot[row[fresh], slot[fresh]] = ids
            self._xy = np.concatenate([self._xy, xy[fresh]])
            self._seen = np.concatenate([self._seen, np.full(m, t)])
            self._conf = np.concatenate([self._conf, np.ones(m)])
            self._sigma = np.concatenate([self._sigma, sigma[fresh]])
            self._src = np.concatenate([self._src, row[fresh]])
            self._id = np.concatenate([self._id, ids])
            self._sorted = None

    def _slabs(self):
        """The points sorted for :func:`_near_pairs`, kept while they do not change."""
        if self._sorted is None:
            self._sorted = _sort_points(self._xy)
        return self._sorted

    def _keep(self, mask: np.ndarray) -> None:
        self._sorted = None
        self._xy, self._seen = self._xy[mask], self._seen[mask]
        self._conf, self._sigma = self._conf[mask], self._sigma[mask]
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
        hits = np.zeros(pos.shape[0], dtype=bool)
        if self._id.size == 0 or pos.shape[0] == 0:
            return hits
        xy = self._xy if w_min <= 0.0 else self._xy[self._weights() >= w_min]
        if xy.shape[0] == 0:
            return hits
        x, y = xy[:, 0], xy[:, 1]
        if pos.shape[0] * x.size <= _DENSE_PAIRS:  # every pair, as (k, M) arrays
            dx, dy = x[None, :] - pos[:, 0:1], y[None, :] - pos[:, 1:2]
            ax_x, ax_y = ax[:, 0:1], ax[:, 1:2]
            ell, h = reach[:, None], half[:, None]
        else:  # the pairs of the slabs; 1-D gathers as in _clear_free
            slabs = self._slabs() if xy is self._xy else None
            si, pi = _near_pairs(xy, pos, np.hypot(reach, half), slabs)
            dx, dy = x[pi] - pos[:, 0][si], y[pi] - pos[:, 1][si]
            ax_x, ax_y = ax[:, 0][si], ax[:, 1][si]
            ell, h = reach[si], half[si]
        along = dx * ax_x + dy * ax_y
        across = dy * ax_x - dx * ax_y
        inside = (along >= 0.0) & (along <= ell) & (np.abs(across) <= h)
        if inside.ndim == 2:
            return inside.any(axis=1)
        hits[si[inside]] = True
        return hits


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
