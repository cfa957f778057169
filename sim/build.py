"""Building the two nodes of the in-process simulation from the configuration files.

The supervisor node comes from ``config/controllers.toml``, ``ess.toml`` and ``node.toml``
(:meth:`supervisor.node.SupervisorNode.from_config`), the plant node from a
:class:`~plant_sim.params.PlantParams`, an operator and the supervisor's control period and
counter tolerance, so the two agree on the time base and on the receive rule.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ess.messages import MessageCodec, load_codec
from plant_sim.node import OperatorSource, PlantNode
from plant_sim.params import PlantParams, load_plant_params
from plant_sim.plant import InitialConditions, Plant
from supervisor.node import SupervisorNode


def build_supervisor(
    *,
    method: str | None = None,
    ess_enabled: bool | None = None,
    controllers: tuple[str | Path, ...] = (),
    ess: tuple[str | Path, ...] = (),
    codec: MessageCodec | None = None,
    ess_overrides: dict[str, Any] | None = None,
) -> SupervisorNode:
    """The supervisor node from config; ``method`` sets both the ESS-restart and the key-start method;
    ``ess_overrides`` (dotted keys of ``config/ess.toml``, e.g. a fleet calibration) are applied last."""
    overrides: dict[str, Any] = {}
    if method:
        overrides["start_method"] = method
        overrides["key_start_method"] = method
    if ess_enabled is not None:
        overrides["ess_enabled"] = ess_enabled
    if ess_overrides:
        from ess.receive import load_bus_config
        from supervisor.ess_params import load_ess_params
        from supervisor.node import load_node_params
        from supervisor.params import load_controller_params

        return SupervisorNode(
            codec or load_codec(),
            load_controller_params(*controllers),
            load_ess_params(*ess, overrides=ess_overrides),
            load_node_params(overrides=overrides or None),
            load_bus_config(),
        )
    return SupervisorNode.from_config(controllers=controllers, ess=ess, node_overrides=overrides or None, codec=codec or load_codec())


def build_plant_node(
    operator: OperatorSource,
    supervisor: SupervisorNode,
    params: PlantParams,
    *,
    initial: InitialConditions | None = None,
    seed: int = 0,
    resolution: str = "auto",
    codec: MessageCodec | None = None,
) -> PlantNode:
    """The plant node that answers ``supervisor``: its control period and counter tolerance."""
    plant = Plant(params, seed=seed, initial=initial)
    plant.set_resolution(resolution)
    return PlantNode(plant, codec or load_codec(), operator, supervisor.dt, max_counter_delta=supervisor.rx.max_counter_delta, bus_cfg=supervisor.bus_cfg)


def build(
    operator: OperatorSource,
    *,
    plant_params: PlantParams | None = None,
    plant_config: tuple[str | Path, ...] = (),
    initial: InitialConditions | None = None,
    seed: int = 0,
    method: str | None = None,
    ess_enabled: bool | None = None,
    controllers: tuple[str | Path, ...] = (),
    ess: tuple[str | Path, ...] = (),
    resolution: str = "auto",
    codec: MessageCodec | None = None,
) -> tuple[PlantNode, SupervisorNode]:
    """A plant node and a supervisor node from the configuration files (``plant_params`` or the
    ``plant_config`` files, default ``config/plant.toml``)."""
    codec = codec or load_codec()
    params = plant_params or load_plant_params(*plant_config)
    sup = build_supervisor(method=method, ess_enabled=ess_enabled, controllers=controllers, ess=ess, codec=codec)
    pn = build_plant_node(operator, sup, params, initial=initial, seed=seed, resolution=resolution, codec=codec)
    return pn, sup
