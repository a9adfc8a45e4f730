"""Direct numpy rasteriser for rgb_array frames (top view: x to the right, y up).

Fast enough to render every step (well under a millisecond per disc); 3D tasks are drawn as
their projection on the xy-plane. Colours are module constants so tests can look for them.
"""

from __future__ import annotations

import numpy as np

BACKGROUND = (255, 255, 255)
AGENT = (40, 90, 220)
AGENT_HIGH = (120, 200, 255)  # 3D: agents above the formation plane shade towards this
LANDMARK = (20, 20, 20)
HAZARD = (250, 200, 200)
HAZARD_EDGE = (220, 60, 60)
FORMATION = (60, 170, 90)
GOAL = (240, 150, 30)
ACTION_ONE = (40, 170, 60)
ACTION_ZERO = (170, 170, 170)

MIN_RADIUS_PX = 2.0


class Canvas:
    """A square image covering [-half_extent, half_extent]^2 in world coordinates."""

    def __init__(self, size_px: int = 400, half_extent: float = 1.5) -> None:
        self.size_px = size_px
        self.half_extent = half_extent
        self.pixels_per_unit = size_px / (2.0 * half_extent)
        self.image = np.empty((size_px, size_px, 3), dtype=np.uint8)
        self.image[:] = BACKGROUND
        centres = (np.arange(size_px) + 0.5) / self.pixels_per_unit - half_extent
        self._x_of_column = centres
        self._y_of_row = centres[::-1]

    def _window(self, centre, reach: float):
        """Row/column slices of the pixels within `reach` of `centre`, and their world coordinates."""
        cx, cy = float(centre[0]), float(centre[1])
        col_lo, col_hi = self._pixel_range(cx - reach, cx + reach)
        row_lo, row_hi = self._pixel_range(-(cy + reach), -(cy - reach))
        xs = self._x_of_column[col_lo:col_hi]
        ys = self._y_of_row[row_lo:row_hi]
        squared = (xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2
        return (slice(row_lo, row_hi), slice(col_lo, col_hi)), np.sqrt(squared)

    def _pixel_range(self, lo: float, hi: float) -> tuple[int, int]:
        first = int(np.floor((lo + self.half_extent) * self.pixels_per_unit))
        last = int(np.ceil((hi + self.half_extent) * self.pixels_per_unit))
        return max(first, 0), min(max(last, 0), self.size_px)

    def disc(self, centre, radius: float, colour) -> None:
        """Filled disc; never smaller than MIN_RADIUS_PX so tiny agents stay visible."""
        radius = max(radius, MIN_RADIUS_PX / self.pixels_per_unit)
        window, distance = self._window(centre, radius)
        self.image[window][distance <= radius] = colour

    def ring(self, centre, radius: float, colour, width_px: float = 2.0) -> None:
        """Circle outline of the given width in pixels."""
        half_width = 0.5 * width_px / self.pixels_per_unit
        window, distance = self._window(centre, radius + half_width)
        self.image[window][np.abs(distance - radius) <= half_width] = colour

    def cross(self, centre, half_size: float, colour, width_px: float = 2.0) -> None:
        """An axis-aligned plus sign, e.g. a goal marker."""
        half_width = 0.5 * width_px / self.pixels_per_unit
        window, _ = self._window(centre, half_size)
        xs = self._x_of_column[window[1]][None, :] - float(centre[0])
        ys = self._y_of_row[window[0]][:, None] - float(centre[1])
        self.image[window][(np.abs(xs) <= half_width) | (np.abs(ys) <= half_width)] = colour


def blend(colour_a, colour_b, weight: float) -> tuple[int, int, int]:
    """(1 - weight) a + weight b, weight clipped to [0, 1]."""
    weight = float(np.clip(weight, 0.0, 1.0))
    return tuple(int(round((1 - weight) * a + weight * b)) for a, b in zip(colour_a, colour_b))


def fitting_half_extent(positions_ND: np.ndarray, default: float, margin: float = 0.15) -> float:
    """The task's default view, widened only when an agent would leave it."""
    if positions_ND.size == 0:
        return default
    return max(default, float(np.max(np.abs(positions_ND[:, :2]))) + margin)
