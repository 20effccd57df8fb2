import numpy as np
import pytest

import magflex as mf

R = 180e-6  # the paper's particle radius


@pytest.fixture
def iron():
    return mf.LinearMaterial(1000.0)


def pair(gap_R, mu=1000.0, direction=(1, 0, 0), radius=R):
    return mf.Particles.row(2, gap=f"{gap_R} R", radius=radius, direction=direction,
                            material={"mu_r": mu})


def beta(mu):
    return (mu - 1.0) / (mu + 2.0)
