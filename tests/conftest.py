import os
import subprocess
import sys

import numpy as np
import pytest

import magflex as mf


@pytest.fixture(scope="session", autouse=True)
def hermetic_disk_cache(tmp_path_factory):
    """The persistent calibration cache (magflex.io.cache) in a folder of this session: the
    suite never reads or writes the user's ~/.cache/magflex (subprocesses inherit it)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MAGFLEX_CACHE_DIR", str(tmp_path_factory.mktemp("magflex-cache")))
        yield

R = 180e-6  # the paper's particle radius


def magflex_cli(command, args, env_extra=None, timeout=300):
    """``python -m magflex.cli COMMAND ARGS`` in a subprocess (a kill test's victim): the
    suite's environment with Agg plots, no inherited ``MAGFLEX_KILL_AT``, plus
    ``env_extra``; returns the CompletedProcess (text output captured)."""
    env = dict(os.environ, MPLBACKEND="Agg")
    env.pop("MAGFLEX_KILL_AT", None)
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-m", "magflex.cli", command, *map(str, args)],
                          capture_output=True, text=True, env=env, timeout=timeout)


@pytest.fixture
def iron():
    return mf.LinearMaterial(1000.0)


def pair(gap_R, mu=1000.0, direction=(1, 0, 0), radius=R):
    return mf.Particles.row(2, gap=f"{gap_R} R", radius=radius, direction=direction,
                            material={"mu_r": mu})


def beta(mu):
    return (mu - 1.0) / (mu + 2.0)


C_LAW = 1e-9  # N m^4 / T^2: F = C B^2 / d^4 between particles 0 and 1 of the model problems


def dipole_law(X, B):
    """Attractive central force c B^2/d^4 with its exact stiffness (a model force law)."""
    r = X[1] - X[0]
    d = np.linalg.norm(r)
    e = r / d
    F1 = -C_LAW * B ** 2 / d ** 4 * e
    K11 = C_LAW * B ** 2 * (4 / d ** 5 * np.outer(e, e) - (np.eye(3) - np.outer(e, e)) / d ** 5)
    K = np.block([[K11, -K11], [-K11, K11]])
    return np.array([-F1, F1]), np.zeros((2, 3)), K


def small_rod_design(name="small", material="silicone", B="150 mT", sweep="0:150 mT:6"):
    """A 3-particle free strip (rod model) that is cheap to calibrate and sweep."""
    return f"""name = "{name}"
[particles]
radius = "180 um"
material = "iron"
layout = {{ kind = "row", count = 3, gap = "1.0 R", direction = [1, 0, 0] }}
[field]
B = "{B}"
direction = [1, 0, 0]
[matrix]
material = "{material}"
length = "2.2 mm"
width = "0.6 mm"
thickness = "0.5 mm"
bc = "free"
model = "rod"
n_elements = 40
[deform]
field = "{sweep}"
"""


def simple_swimmer_toml(name, program, fluid, environment, simulation):
    """The tests' cheap swimmer in time: the built-in template with 8 elements per arm, rigid
    roots, the Stokes local compliance and dipole magnetics (no 3D calibration, fast solves);
    ``program``, ``fluid``, ``environment`` and ``simulation`` are the bodies (TOML lines) of
    those tables."""
    return f"""name = "{name}"
[robot]
material = "silicone-stable"
template = "swimmer"
local_compliance = "stokes"
joints = "rigid"
[robot.parameters]
n_elements = 8
[program]
{program}
[fluid]
{fluid}
[environment]
{environment}
[solver]
method = "dipole"
[simulation]
{simulation}
"""
