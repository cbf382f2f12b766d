"""The eq. 19 feature transformer."""
import numpy as np
import pytest
from sklearn.base import clone

from granrom.core.rom.features import OccupancyControlFeatures, stack_inputs


def _inputs():
    P = np.array([[0.0, 1200.0, 5.0], [1500.0, 0.0, 0.0]], np.float32)
    J = np.array([[0.3, 2.0], [0.5, -1.0]], np.float32)
    return P, J, stack_inputs(P, J)


def test_shapes_and_values_without_constant():
    P, J, X = _inputs()
    f = OccupancyControlFeatures(n_controls=2).fit(X)
    assert f.fit(X) is f
    assert (f.n_voxels_, f.n_controls_, f.n_columns_per_voxel_, f.n_features_out_) == (3, 2, 2, 6)
    Z = f.transform(X)
    assert Z.dtype == np.float32 and Z.shape == (2, 6)
    # x[i * nj + k] = H_i J_k
    np.testing.assert_allclose(Z[0], [0, 0, 0.3, 2.0, 0.3, 2.0], rtol=1e-6)
    np.testing.assert_allclose(Z[1], [0.5, -1.0, 0, 0, 0, 0], rtol=1e-6)
    np.testing.assert_allclose(f.occupancy_frequency_, [0.5, 0.5, 0.5])


def test_constant_entry_and_threshold():
    P, J, X = _inputs()
    f = OccupancyControlFeatures(n_controls=2, add_constant=True, occupancy_threshold=10.0).fit(X)
    Z = f.transform(X)
    assert Z.shape == (2, 9)
    # voxel 2 of sample 0 has 5 kg/m^3 < threshold: empty
    np.testing.assert_allclose(Z[0], [0, 0, 0, 0.3, 2.0, 1.0, 0, 0, 0], rtol=1e-6)
    np.testing.assert_allclose(Z[1], [0.5, -1.0, 1.0, 0, 0, 0, 0, 0, 0], rtol=1e-6)
    assert list(f.get_feature_names_out()[:3]) == ["H0*J0", "H0*J1", "H0*const"]


def test_equals_outer_product_definition():
    rng = np.random.default_rng(3)
    P = np.where(rng.random((7, 11)) < 0.4, 1500.0, 0.0)
    J = rng.random((7, 2))
    Z = OccupancyControlFeatures(n_controls=2).fit_transform(stack_inputs(P, J, dtype=np.float64))
    for n in range(7):
        np.testing.assert_allclose(Z[n], np.outer(P[n] > 0, J[n]).reshape(-1), rtol=1e-6)


def test_clone_and_bad_input():
    P, J, X = _inputs()
    f = OccupancyControlFeatures(n_controls=2, add_constant=True)
    assert clone(f).get_params() == f.get_params()
    with pytest.raises(ValueError, match="n_controls"):
        OccupancyControlFeatures(n_controls=-1).fit(X)
    with pytest.raises(ValueError, match="add_constant"):
        OccupancyControlFeatures(n_controls=0).fit(X)
    with pytest.raises(ValueError, match="occupancy_threshold"):
        OccupancyControlFeatures(n_controls=2, occupancy_threshold=-1.0).fit(X)
    f.fit(X)
    with pytest.raises(ValueError):
        f.transform(X[:, :4])
    bad = X.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError):
        f.transform(bad)
