"""birefjax.color.delta_e_ab (CIE 1976 ΔE*ab) against hand-worked CIELAB
values and colour-science's own ``delta_E(..., method="CIE 1976")``."""

import colour
import numpy as np
import pytest

from birefjax.color import delta_e_ab, xyz_to_lab

D65 = colour.xy_to_XYZ(colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"])  # Y = 1


def test_hand_worked_lab():
    """White → (100, 0, 0); black → (0, 0, 0); a grey of Y = 0.18: L* = 116·0.18^(1/3) − 16 = 49.496."""
    np.testing.assert_allclose(xyz_to_lab(D65), [100.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(xyz_to_lab(np.zeros(3)), [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(xyz_to_lab(0.18 * D65), [116 * 0.18 ** (1 / 3) - 16, 0.0, 0.0], atol=1e-9)
    # white_y: the same grey given in units where white has Y = 5
    np.testing.assert_allclose(xyz_to_lab(5 * 0.18 * D65, white_y=5.0), xyz_to_lab(0.18 * D65), atol=1e-12)
    assert float(delta_e_ab(D65, np.zeros(3))) == pytest.approx(100.0)


def test_matches_colour_science_delta_e():
    rng = np.random.default_rng(1)
    a, b = rng.uniform(0.0, 1.2, (2, 4, 5, 3))
    got = delta_e_ab(a, b, white_y=1.2)
    want = colour.delta_E(colour.XYZ_to_Lab(a / 1.2), colour.XYZ_to_Lab(b / 1.2), method="CIE 1976")
    assert got.shape == (4, 5)
    np.testing.assert_allclose(got, want, rtol=1e-12)
