"""The live rerun dashboard: a recorder tapping the graph, the drawing registry, the viewer."""
