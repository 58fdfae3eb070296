"""The two spot cases the oblique-table scripts share (papers/oblique_diag.py, oblique_tfit.py):
the seed material and calcite (n_o, Δn at 589.3 nm) with the optic axis tilted 60° in the plane of
incidence, at an incidence given in degrees, and the 24 pixel centres of a ±4 mm map."""
import math

import numpy as np

from birefjax.fit.beam_spot import medium_params, optic_axis_from_angles
from birefjax.materials import birefringence, seed_table2_medium


def spot_cases(incidence_deg):
    """``(materials, centres)``: ``{"calcite": params, "seed": params}`` and the map's pixel centres (mm)."""
    ax = tuple(float(v) for v in optic_axis_from_angles(math.radians(60), 0.0))
    seed = medium_params(seed_table2_medium(ax), incidence=math.radians(incidence_deg))
    seed["axis_theta"], seed["axis_phi"] = math.radians(60), 0.0
    n_o, dn = birefringence("calcite", 589.3)
    edges = np.linspace(-4, 4, 25)
    return {"calcite": dict(seed, n_o=float(n_o), delta_n=float(dn)), "seed": seed}, 0.5 * (edges[1:] + edges[:-1])
