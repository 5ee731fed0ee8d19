"""Seeded random three-obstacle scenes for planner-level FSM trials (no controller).

A scene: the testbed arm (L = 4.88 m, plate half-width 0.15 m), straight or bent (its
rest shape the modal IK of an end moved sideways by up to ±1 m on the first θ mode's
shape); three circles of radius 8–15 cm, each on a random side of the arm, aimed at a
point within a quarter bay of a random side-sonar station, come in along the outward
normal from 0.3 m farther out over ``APPROACH`` slow cycles and stop with their edge
5–15 cm from the arm's surface. The FSM reads the ten side sonars of the paper's layout
each slow cycle as the true nearest distance inside each 10° half-angle cone (no noise,
the blind zone reports 0.10 m), on the FSM's own shape.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from planner.fsm import FSMConfig, FSMState, fsm_step
from planner.ik import solve_ik
from planner.kinematics import ModalKinematics
from planner.modes import ModeSet
from planner.pose import Pose
from planner.sensors import SensorArray
from planner.world import Circle, PlacedWorld

L = 4.88
HALF_WIDTH = 0.15
SLOW_HZ = 1.0 / 0.016  # the slow loop's rate (one sonar firing per cycle, 16 ms)
APPROACH = 30  # slow cycles of the obstacles' approach
#: The controller's default FSM settings (ControllerConfig.fsm).
_US = SensorArray.testbed(L).select("us")
_SIDE = [i for i, sp in enumerate(_US.specs) if sp.side != "front"]
S = _US.s[_SIDE]
SIDES = _US.side[_SIDE]
_COS, _SIN = _US.cos_a[_SIDE], _US.sin_a[_SIDE]
_MIN, _MAX = _US.min_range[_SIDE], _US.max_range[_SIDE]


class Scene(NamedTuple):
    a0: np.ndarray  # (N,) rest shape
    centres: np.ndarray  # (3, 2) stop positions (m)
    outward: np.ndarray  # (3, 2) unit approach directions (from the arm outward)
    radii: np.ndarray  # (3,) m


def kinematics(n_modes: int) -> ModalKinematics:
    """The FSM kinematics of ``ModeSet.fourier(n_modes, 1)`` with the side sonars."""
    return ModalKinematics(ModeSet.fourier(n_modes, 1), L, 100, S)


def scene(seed: int, kin: ModalKinematics) -> Scene:
    rng = np.random.default_rng([seed, 14])
    a0 = np.zeros(kin.size)
    if rng.random() < 0.5:  # bent: an end moved sideways on the first mode's shape
        a = a0.copy()
        a[0] = rng.uniform(-0.6, 0.6)
        a0 = solve_ik(kin, Pose(*kin.end_pose(a)), a0, tolerance=1e-9).a
    bb = kin.backbone(a0)
    bay = L / 10
    stations = rng.choice(S.size // 2, 3, replace=False)
    centres, outward, radii = [], [], []
    for st in stations:
        side = rng.choice([-1.0, 1.0])
        s = float(S[2 * st]) + rng.uniform(-0.25, 0.25) * bay
        r = rng.uniform(0.08, 0.15)
        gap = rng.uniform(0.05, 0.15)
        ends = bb.at([s - 1e-3 * L, s + 1e-3 * L]).points
        u = (ends[1] - ends[0]) / np.linalg.norm(ends[1] - ends[0])
        out = np.array([u[1], -u[0]]) * side
        centres.append(bb.at([s]).points[0] + out * (HALF_WIDTH + gap + r))
        outward.append(out)
        radii.append(r)
    return Scene(a0, np.array(centres), np.array(outward), np.array(radii))


def world_at(sc: Scene, cycle: int) -> PlacedWorld:
    """The obstacles at a slow cycle (approaching for ``APPROACH`` cycles, then still)."""
    lag = 0.3 * max(0.0, 1.0 - cycle / APPROACH)
    return PlacedWorld.of(
        *(
            Circle(f"o{i}", tuple(c + lag * o), float(r))
            for i, (c, o, r) in enumerate(zip(sc.centres, sc.outward, sc.radii, strict=True))
        )
    )


def readings(kin: ModalKinematics, a: np.ndarray, world: PlacedWorld) -> np.ndarray:
    """The side sonars' ranges (10,) m on shape a (inf: no echo; blind zone: 0.10 m)."""
    ks = kin._evaluate(a)
    d = world._cone_distance(ks.points, ks.normals * SIDES[:, None], _COS, _SIN, _MAX)
    return np.where(np.isfinite(d), np.maximum(d, _MIN), np.inf)


def surface_points(sc: Scene, per_circle: int = 24) -> np.ndarray:
    """(3 · per_circle, 2) m: points on the stopped circles, as a map would hold them."""
    t = np.linspace(0.0, 2.0 * np.pi, per_circle, endpoint=False)
    ring = np.stack([np.cos(t), np.sin(t)], axis=-1)
    return np.concatenate([c + r * ring for c, r in zip(sc.centres, sc.radii, strict=True)])


class Trial(NamedTuple):
    delta_a: np.ndarray  # (cycles,) ‖δa‖ per slow cycle
    end_error: np.ndarray  # (cycles,) ‖x_d − x(a)‖ of the end position (m)
    state: FSMState


def run(seed: int, kin: ModalKinematics, cfg: FSMConfig, cycles: int, *, mapped=False):
    """Run the FSM on one scene for ``cycles`` slow cycles (target: the rest end pose)."""
    sc = scene(seed, kin)
    target = Pose(*kin.end_pose(sc.a0))
    state = FSMState.at_rest(sc.a0)
    points = surface_points(sc) if mapped else None
    da, err = [], []
    for c in range(cycles):
        w = world_at(sc, c)
        pts = points if (mapped and c >= APPROACH) else None
        step = fsm_step(kin, state, target, readings(kin, state.a, w), SIDES, cfg,
                        obstacle_points=pts)  # fmt: skip
        state = step.state
        da.append(float(np.linalg.norm(step.delta_a)))
        err.append(float(np.hypot(*step.end_error[:2])))
    return Trial(np.array(da), np.array(err), state)
