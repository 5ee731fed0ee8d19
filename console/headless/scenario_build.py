"""Turn a validated scenario into a controller configuration."""

from __future__ import annotations

from dataclasses import replace

from console.headless.scenario import ScenarioError, ScenarioModel, build_world
from console.runtime.controller import ControllerConfig
from planner.mechanism import VGTSpec
from planner.sensors import SensorArray


def controller_config(model: ScenarioModel) -> ControllerConfig:
    """The :class:`ControllerConfig` a scenario describes (ScenarioError if inconsistent)."""
    m = model.mechanism
    try:
        spec = VGTSpec.centred(
            n_bays=m.n_bays,
            plate_width=m.plate_width,
            bay_height=m.bay_height,
            side_stroke=m.side_stroke,
            diagonal_stroke=m.diagonal_stroke,
            stroke_margin=m.stroke_margin,
            singular_quality=VGTSpec.paper().singular_quality,
        )
        sensors = SensorArray.testbed(spec.length, spec.n_bays, model.sensors.extra_ir)
        if model.sensors.ir_threshold != 0.1016:
            sensors = SensorArray(
                tuple(
                    sp.with_threshold(model.sensors.ir_threshold) if sp.kind == "ir" else sp
                    for sp in sensors.specs
                )
            )
    except ValueError as exc:
        raise ScenarioError(f"scenario {model.scenario.name!r}: mechanism/sensors: {exc}") from None
    base = ControllerConfig.testbed()
    p = model.planner
    return replace(
        base,
        spec=spec,
        sensors=sensors,
        world=build_world(model),
        servo_hz=model.rates.servo_hz,
        fast_hz=model.rates.fast_hz,
        sonar_interval_s=model.rates.sonar_interval_ms * 1e-3,
        fsm_modes=p.fsm_modes,
        fsm_stretch_modes=p.fsm_stretch_modes,
        fsm=replace(base.fsm, safe_distance=p.safety_distance),
        fsm_enabled=p.fsm,
        psm_enabled=p.psm,
        lsrf=p.lsrf,
        seed=model.scenario.seed,
        extra_ir=model.sensors.extra_ir,
    )
