"""Links carry bytes between a device's far side (emulator or real device) and its driver.

One small base class (`Link`) and one module per transport, found by URL scheme through the
``continuum_hil.links`` entry points, python-can style. ``memory`` is built in: the bytes go
through the simulated-time event queue with the link's latency, in the same order and framing
as on the OS transport.
"""

from hil.links.base import Link, LinkAddress, open_link, parse_link_address
from hil.links.memory import MemoryLink, MemoryLinkParams

__all__ = ["Link", "LinkAddress", "MemoryLink", "MemoryLinkParams", "open_link",
           "parse_link_address"]
