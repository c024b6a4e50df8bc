"""A progress bar for a simulated-time run (rich), for commands that run one long scenario."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn


@contextmanager
def sim_progress(label: str, total_s: float) -> Iterator[Callable[[float], None]]:
    """Yield a callback ``f(t_s)`` that moves a bar of ``total_s`` simulated seconds (on
    stderr, so that a command's own output stays clean)."""
    with Progress(TextColumn("[bold]{task.description}[/]"), BarColumn(),
                  TextColumn("{task.completed:.0f}/{task.total:.0f} s sim"),
                  TimeElapsedColumn(), console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task(label, total=total_s)
        yield lambda t: bar.update(task, completed=t)
