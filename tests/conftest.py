"""Shared fixtures: the packaged parameters and small helpers (tests make their own small data)."""

import numpy as np
import pytest

from odin_id.params import load_params


@pytest.fixture(scope="session")
def table2():
    return load_params()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def holding_control(params):
    """Six DOF control that holds ODIN at rest at zero attitude against the net weight and the CB offset.

    From the equations of docs/model.md at phi = theta = 0: phi_nu3 = -G, tau1 = rho g V yB,
    tau2 = -rho g V xB.
    """
    xb, yb, _ = params.cb_m
    return np.array([0.0, 0.0, -params.net_weight_N, params.rho_g_V_N * yb, -params.rho_g_V_N * xb, 0.0])
