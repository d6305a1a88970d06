"""The per-cluster Gaussian density (`reconstruct.count.density`) against its definition.

The oracle is `reconstruct.count.gaussian_density_brute`: every (point, centre) pair evaluated.
"""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct.count import gaussian_density, gaussian_density_brute


# --------------------------------------------------------------------------- #
# Density
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("n_centres", [7, 600])  # 600 > the dense-path limit: KD-tree path
def test_gaussian_density_matches_brute_force(n_centres):
    rng = np.random.default_rng(n_centres)
    C = rng.normal(0, 2e-3, (n_centres, 3)) + [0.3, 0.1, 1.0]
    c_lab = rng.integers(0, 2, n_centres)
    c_lab[: n_centres - 2] = 0  # one big cluster, one small
    P = rng.normal(0, 3e-3, (500, 3)) + [0.3, 0.1, 1.0]
    p_lab = rng.choice([0, 1, 5], 500)  # label 5 has no centres -> density 0
    sigma = 1e-3
    got = gaussian_density(P, p_lab, C, c_lab, sigma)
    want = gaussian_density_brute(P, p_lab, C, c_lab, sigma)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert np.all(got[p_lab == 5] == 0.0)
    # Unnormalised: a lone centre contributes exactly 1 at its own position.
    one = gaussian_density(C[:1], [0], C[:1], [0], sigma)
    assert one[0] == pytest.approx(1.0)


def test_gaussian_density_rejects_bad_groups():
    P, C = np.zeros((4, 3)), np.zeros((2, 3))
    with pytest.raises(ValueError, match=r"point_groups must be \(n,\) = \(4,\) integers; got shape \(3,\)"):
        gaussian_density(P, [0, 0, 0], C, [0, 0], 1e-3)
    with pytest.raises(
        ValueError, match=r"centre_groups must be \(n,\) = \(2,\) integers; got shape \(2,\), dtype float64"
    ):
        gaussian_density(P, [0, 0, 0, 0], C, [0.0, 1.0], 1e-3)
