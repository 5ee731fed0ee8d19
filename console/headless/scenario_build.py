"""Turn a validated scenario into a controller configuration."""

from __future__ import annotations

from dataclasses import replace

from console.headless.scenario import (
    ScenarioError,
    ScenarioModel,
    SensorLayoutError,
    build_world,
    sensor_layout,
)
from console.runtime.controller import ControllerConfig
from planner.mechanism import VGTSpec
from planner.sensors import SensorArray, SensorSpec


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
        sensors = SensorArray(sensor_layout(model, spec.length))
        sensors = _sensor_models(sensors, model.sensors)
    except SensorLayoutError as exc:
        raise ScenarioError(f"scenario {model.scenario.name!r}: {exc}") from None
    except ValueError as exc:
        raise ScenarioError(f"scenario {model.scenario.name!r}: mechanism/sensors: {exc}") from None
    base = ControllerConfig.testbed()
    p = model.planner
    fsm = replace(base.fsm, safe_distance=p.safety_distance)
    if p.push_gain is not None:
        fsm = replace(fsm, push_gain=p.push_gain)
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
        fsm=fsm,
        fsm_enabled=p.fsm,
        psm_enabled=p.psm,
        lsrf=p.lsrf,
        seed=model.scenario.seed,
        sensor_buses=model.sensors.buses,
        obstacle_map=p.obstacle_map,
        obstacle_map_decay_s=p.obstacle_map_decay_s,
    )


def _sensor_models(sensors: SensorArray, s) -> SensorArray:
    """The layout with the scenario's sensor models; unchanged (the same object) when the
    scenario keeps every default, so default runs draw exactly the same noise."""
    defaults = type(s)()
    if (s.ir_threshold, s.us_accuracy, s.ir_false_positive, s.ir_false_negative) == (
        defaults.ir_threshold, defaults.us_accuracy,
        defaults.ir_false_positive, defaults.ir_false_negative,
    ):  # fmt: skip
        return sensors

    def model(sp: SensorSpec) -> SensorSpec:
        if sp.kind == "ir":
            sp = sp.with_threshold(s.ir_threshold) if s.ir_threshold != sp.max_range else sp
            return replace(
                sp, false_positive=s.ir_false_positive, false_negative=s.ir_false_negative
            )
        return replace(sp, accuracy=s.us_accuracy)

    return SensorArray(tuple(model(sp) for sp in sensors.specs))
