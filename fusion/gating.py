"""Innovation gating with re-lock, shared by every fuser so that they reject alike.

A measurement whose squared Mahalanobis distance to the prediction exceeds the chi-square
``probability`` quantile is rejected (a SLAM jump after relocalisation, an EM sensor at the edge
of its field). A source rejected ``relock_after`` times in a row is taken anyway next time:
after a long gap the prediction, not the sensor, is usually what went wrong.

The gate also keeps each source's normalised innovation squared (NIS, the same ``d²``) over the
measurements it lets through: a consistency check a lab can run without truth. With the
measurement's own stated covariance and a consistent prediction its mean is ``dim``; below,
the covariances are too large (conservative), above, too small. Samples of a time-correlated
error are not independent, so the mean has no tight bounds; it says which way, not how sure.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from scipy.stats import chi2


@dataclass
class InnovationGate:
    """Chi-square gate on ``d²`` of dimension ``dim``, with per-source counters."""

    probability: float
    dim: int = 3
    relock_after: int = 10
    rejected: dict[str, int] = field(default_factory=dict)
    relocked: dict[str, int] = field(default_factory=dict)
    in_a_row: dict[str, int] = field(default_factory=dict)
    nis_sum: dict[str, float] = field(default_factory=dict)
    """Sum of the ``d²`` of the measurements let through, per source ..."""
    nis_count: dict[str, int] = field(default_factory=dict)
    """... and how many (the fusers' own ``accepted`` also counts factors that are not gated)."""

    def __post_init__(self) -> None:
        if not 0.5 < self.probability < 1.0:
            raise ValueError(f"gate_probability must be in (0.5, 1), got {self.probability}")
        self.threshold = float(chi2.ppf(self.probability, self.dim))

    def rejects(self, d2: float, source: str) -> bool:
        """True when this measurement is rejected (and counted)."""
        if d2 <= self.threshold:
            self.in_a_row[source] = 0
            self._accept(d2, source)
            return False
        if self.in_a_row.get(source, 0) >= self.relock_after:
            self.in_a_row[source] = 0
            self.relocked[source] = self.relocked.get(source, 0) + 1
            self._accept(d2, source)
            return False
        self.in_a_row[source] = self.in_a_row.get(source, 0) + 1
        self.rejected[source] = self.rejected.get(source, 0) + 1
        return True

    def _accept(self, d2: float, source: str) -> None:
        self.nis_sum[source] = self.nis_sum.get(source, 0.0) + d2
        self.nis_count[source] = self.nis_count.get(source, 0) + 1

    def nis_figures(self) -> dict[str, float]:
        """``{"nis_mean.<source>": mean d²}`` over the accepted measurements, per source."""
        return {f"nis_mean.{src}": self.nis_sum[src] / n
                for src, n in sorted(self.nis_count.items()) if n}
