"""The blueprint sent with every recording: 3D world, tip camera, time series, event log."""

from __future__ import annotations

import rerun.blueprint as rrb


def blueprint() -> rrb.Blueprint:
    """Layout of the dashboard (views by entity path, see the README)."""
    world = rrb.Spatial3DView(origin="world", name="robot, fiber, EM, estimates, reference",
                              contents=["world/**"])
    camera = rrb.Spatial2DView(origin="camera", name="tip camera (template, features)")
    series = rrb.Tabs(
        rrb.TimeSeriesView(origin="fbg", name="FBG wavelength (nm)"),
        rrb.TimeSeriesView(origin="metrics", name="tracking error, path deviation (mm)",
                           contents=["metrics/tracking_error_mm",
                                     "metrics/path_deviation_mm"]),
        rrb.TimeSeriesView(origin="metrics/estimate_error_mm",
                           name="estimate error vs truth (mm)"),
        rrb.TimeSeriesView(origin="metrics/actuator", name="actuators: command vs position"),
        rrb.TimeSeriesView(origin="metrics", name="all metrics"),
        active_tab=1,
    )
    events = rrb.TextLogView(origin="events", name="events")
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(world, events, row_shares=[3, 1]),
                       rrb.Vertical(camera, series, row_shares=[1, 1]),
                       column_shares=[3, 2]),
        rrb.TimePanel(state="collapsed", timeline="sim_time"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )
