"""Progress bars (rich) for simulated-time runs: the one look of ``hil run`` and of commands
that run one long scenario (calibrations)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn


def sim_bar(console: Console, transient: bool = False) -> Progress:
    """A bar whose tasks count simulated seconds: label, bar, ``t / total s sim``, wall time."""
    return Progress(TextColumn("[bold]{task.description}[/]"), BarColumn(),
                    TextColumn("{task.completed:.1f}/{task.total:.1f} s sim"),
                    TimeElapsedColumn(), console=console, transient=transient)


@contextmanager
def sim_progress(label: str, total_s: float) -> Iterator[Callable[[float], None]]:
    """Yield a callback ``f(t_s)`` that moves a bar of ``total_s`` simulated seconds (on
    stderr, so that a command's own output stays clean)."""
    with sim_bar(Console(stderr=True), transient=True) as bar:
        task = bar.add_task(label, total=total_s)
        yield lambda t: bar.update(task, completed=t)
