"""The thesis models' matrices written out by hand from their free-body diagrams (eq. 7.3,
8.3, 9.3), so that a wrong assembly in the builders cannot agree with itself."""

import numpy as np

from busdoor_ros.core.models import build


def chain(a1, a2, a3):
    """Wall - a1 - mass 1 - a2 - mass 2 - a3 - wall (springs or dampers)."""
    return np.array([[a1 + a2, -a2], [-a2, a2 + a3]])


def test_2dof_chain_k1_k2_k3():
    p = {"m1": 30.0, "m2": 50.0, "k1": 1e5, "k2": 2e5, "k3": 3e5, "c1": 10.0, "c2": 20.0,
         "c3": 40.0}
    model = build("2dof", p)
    np.testing.assert_array_equal(model.M, np.diag([30.0, 50.0]))
    np.testing.assert_array_equal(model.K, chain(1e5, 2e5, 3e5))
    np.testing.assert_array_equal(model.C, chain(10.0, 20.0, 40.0))


def test_2d_one_mass_in_x_and_y():
    p = {"m": 80.0, "k1x": 1e5, "k2x": 2e5, "k1y": 3e5, "k2y": 4e5, "c1x": 1.0, "c2x": 2.0,
         "c1y": 3.0, "c2y": 4.0}
    model = build("2d", p)
    np.testing.assert_array_equal(model.M, np.diag([80.0, 80.0]))
    np.testing.assert_array_equal(model.K, np.diag([3e5, 7e5]))
    np.testing.assert_array_equal(model.C, np.diag([3.0, 7.0]))


def test_2d2dof_two_masses_in_x_and_y_ordered_1x_2x_1y_2y():
    names = ("k1x", "k2x", "k3x", "k1y", "k2y", "k3y", "c1x", "c2x", "c3x", "c1y", "c2y", "c3y")
    values = (1e5, 2e5, 3e5, 4e5, 5e5, 6e5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    p = {"m1": 30.0, "m2": 50.0, **dict(zip(names, values, strict=True))}
    model = build("2d2dof", p)
    z = np.zeros((2, 2))
    np.testing.assert_array_equal(model.M, np.diag([30.0, 50.0, 30.0, 50.0]))
    np.testing.assert_array_equal(
        model.K, np.block([[chain(1e5, 2e5, 3e5), z], [z, chain(4e5, 5e5, 6e5)]]))
    np.testing.assert_array_equal(
        model.C, np.block([[chain(1.0, 2.0, 3.0), z], [z, chain(4.0, 5.0, 6.0)]]))
