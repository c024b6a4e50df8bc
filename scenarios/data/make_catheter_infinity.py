"""Write ``catheter-infinity-60x30.csv``: the catheter's "∞" path of thesis §5.7.6 (ch5-infinity).

A sideways figure eight of 60 x 30 mm (lemniscate of Gerono), 600 points from its crossing:
y = 30 sin t (the 60 mm), x = 35 + 15 sin t cos t (the 30 mm), z = 60 mm, t = 2 pi k / 600.
Its plane is normal to the catheter axis and its centre 35 mm off it, so the tip stays 27-48 mm
from the axis (bend, rotation and insertion all move, the knob reverses four times per loop, and
the rotation never meets the singular straight shape). Not traced from the thesis's figure.
Run: ``python scenarios/data/make_catheter_infinity.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

N_POINTS = 600
HEADER = """# Thesis §5.7.6: sideways figure eight (lemniscate of Gerono), 60 mm along y x 30 mm
# along x, centred 35 mm off the catheter axis at z = 60 mm (robot base frame, mm),
# 600 points from the crossing, first along +y. Made by numpy: y = 30 sin t,
# x = 35 + 15 sin t cos t, t = 2 pi k / 600.
x_mm,y_mm,z_mm
"""


def main() -> None:
    t = np.linspace(0.0, 2 * np.pi, N_POINTS, endpoint=False)
    x, y = 35.0 + 15.0 * np.sin(t) * np.cos(t), 30.0 * np.sin(t)
    rows = "".join(f"{a:.6f},{b:.6f},{60.0:.6f}\n" for a, b in zip(x, y, strict=True))
    (Path(__file__).parent / "catheter-infinity-60x30.csv").write_text(HEADER + rows)


if __name__ == "__main__":
    main()
