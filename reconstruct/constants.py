"""Physical constants that set the scale of every stage."""

from __future__ import annotations

SEED_DIAMETER_M = 0.0033
"""Mean sorghum seed diameter reported by the paper (3.3 mm), metres."""

SEED_RADIUS_M = SEED_DIAMETER_M / 2
"""Mean sorghum seed radius (1.65 mm), metres: the one length scale that registration and counting
derive their thresholds from."""
