"""The insertion protocol of Tables I and II and Fig. 5 from ``clipfix-experiment``'s arguments."""

from __future__ import annotations

import argparse
from dataclasses import fields, replace
from typing import Any

from common.errors import ConfigError
from services.core.estimator import EstimatorConfig
from services.tools.experiment.trials import (
    Protocol,
)
from sim.scene import SensorModel, load_scene


def _sensor_overrides(base: SensorModel, items: list[str]) -> SensorModel:
    known = {f.name: f.type for f in fields(SensorModel)}
    kw: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in known:
            raise ConfigError("--sensor", item, f"must be KEY=VALUE with KEY one of {sorted(known)}")
        if name == "friction_in_estimate":
            if value.lower() not in ("true", "false"):
                raise ConfigError("--sensor", item, "must be true or false")
            kw[name] = value.lower() == "true"
        else:
            try:
                kw[name] = float(value)
            except ValueError:
                raise ConfigError("--sensor", item, f"{value!r} must be a number") from None
    return replace(base, **kw)


def protocol_of(args: argparse.Namespace) -> Protocol:
    scene = load_scene(args.scene)
    return Protocol(
        T_push_s=args.T_push_s,
        F_push_n=args.F_push_n,
        sensor=_sensor_overrides(scene.sensor, args.sensor),
        robot_seed=args.robot_seed,
        estimator=EstimatorConfig(),
        vary=not args.no_variation,
    )
