"""continuum-hil framework core: messages, ports, nodes, graph, clocks, links, scenarios, CLI.

The core never imports a concrete device, plant or controller; those are found by name through
the registry (`hil.registry`), which reads Python entry points.
"""

from hil.errors import GraphError, HilError, ScenarioError

__all__ = ["GraphError", "HilError", "ScenarioError"]
