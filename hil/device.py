"""The device contract: how a device family puts its emulator and driver into a graph.

A device family (``devices/<family>/``) registers a `Device` subclass under the
``continuum_hil.devices`` entry points. The scenario's ``[devices.NAME]`` table gives its
``type``, ``rate_hz``, ``link`` and family parameters (validated against ``Params``).

* ``link = "memory"``: the family adds its emulator node (reading ``PlantState`` from the
  plant) and its driver node, joined by an in-memory byte link (simulated time).
* ``link = "udp://..."`` (or serial, socketcand, http): only the driver node is added and its
  endpoint is bound to the real transport; the far side is a real device or ``hil serve``.

Either way the driver is the same code, and bytes always go through the codec. `Device.add_pair`
makes that choice, once, for every family.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

from hil.components import AssemblyContext, Component
from hil.links.memory import MemoryLinkParams
from hil.node import Node

__all__ = ["AssemblyContext", "Device", "DeviceParams"]


@dataclass(frozen=True)
class DeviceParams:
    """Fields every device table has (families extend this dataclass)."""

    rate_hz: float = 100.0
    link: str = "memory"
    latency_s: float = 1e-4
    jitter_s: float = 0.0
    drop_probability: float = 0.0

    @property
    def on_memory_link(self) -> bool:
        """True for ``link = "memory"``: emulator and driver in one graph (simulated time)."""
        return self.link == "memory"

    def memory_link_params(self, ordered: bool = True) -> MemoryLinkParams:
        return MemoryLinkParams(self.latency_s, self.jitter_s, self.drop_probability, ordered)


class Device(Component):
    """Base of a device family's graph factory (`hil.components` protocol): ``add`` returns the
    driver's output paths.

    ``role = "sensor"``: the outputs are measurements (traced as ``dev.<name>.<output>``).
    ``role = "actuator"`` (drives): ``add`` returns ``{"command": input path taking the
    controller's ActuatorCommand, "actuator_track" (sampled ActuatorTrack) or "actuators"
    (ActuatorState): output path of the rotor positions the plant follows (emulated drives
    only), "state": measured ActuatorState}`` and the assembler routes the control loop
    through the device's bytes.
    """

    Params: ClassVar[type[DeviceParams]] = DeviceParams
    role: ClassVar[str] = "sensor"
    disturbance_kinds: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        """Add emulator (memory link only) and driver nodes; return {output name: path}."""
        raise NotImplementedError

    @staticmethod
    def add_pair(params: DeviceParams, ctx: AssemblyContext, driver: Node,
                 emulator: Callable[[str], Node],
                 wire: MemoryLinkParams | None = None) -> str | None:
        """Add ``driver`` and, on a memory link, its emulator; return the emulator's name.

        ``link = "memory"``: ``emulator(f"{driver.name}_emulator")`` builds the emulator node
        (called only then), its ``plant`` input reads ``ctx.plant_state``, and its ``wire``
        endpoint joins the driver's ``wire`` in memory with ``wire`` (default
        ``params.memory_link_params()``). Any other link: only the driver is added and its
        ``wire`` endpoint is bound to ``params.link``; returns None.
        """
        b = ctx.builder
        b.add(driver)
        if not params.on_memory_link:
            b.external_link(f"{driver.name}.wire", params.link)
            return None
        emu = emulator(f"{driver.name}_emulator")
        b.add(emu)
        b.connect(ctx.plant_state, f"{emu.name}.plant")
        b.memory_link(f"{emu.name}.wire", f"{driver.name}.wire",
                      wire if wire is not None else params.memory_link_params())
        return emu.name
