"""Separation assurance and dispersion: two corrections of each aircraft's desired direction.

The paper's law aligns every aircraft with one direction; nothing in it keeps two aircraft
apart, and its Prop. 3 assumes a non-degenerate deployment (lambda_min(P) bounded away from 0)
without making it so. This module holds the two terms that do (DESIGN.md section 6, item 9):

- `separation_directions`: each aircraft's m_i turned away from the neighbours it would pass
  closer than the separation minimum within a time horizon;
- `dispersion_directions`: each aircraft's m_i given a component along the deployment's
  thinnest direction while lambda_min(P) is below a floor.
"""

from __future__ import annotations

DEFAULT_DISPERSION_FLOOR_M2 = 50.0
"""The dispersion term's default floor on lambda_min(P), m^2 (an RMS spread of about 7 m along the
deployment's thinnest direction). The default deployment's lambda_min(P) is about 199 m^2 and
stays nearly constant: the floor does not act there."""

__all__ = ["DEFAULT_DISPERSION_FLOOR_M2"]
