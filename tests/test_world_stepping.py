"""The world's step on plain floats gives what its numpy stepping gave.

The pieces against their numpy forms on random inputs (to the bit), and six fixed scenarios
(``tests/world_scenarios.py``: a ramp under a proportional hand law, a step, a crush, a slip and
drop, a pour by turning the arm, the bar led about) against the trajectories the numpy stepping
recorded (``tests/data/world_reference.npz``). On the machine that recorded them they agree to the
bit; the tolerance leaves room for another machine's BLAS in the parts still done with numpy.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from microtac_farm.sim.world.physics import (
    NormalLaw,
    balance_normal,
    balance_normal_floats,
    hertz_depth_mm,
    mindlin_floats,
    mindlin_force_n,
    np_sum,
    slip_distance_floats,
    slip_distance_mm,
)

sys.path.insert(0, str(Path(__file__).parent))
import world_scenarios  # noqa: E402

LAW = NormalLaw(joint_n_per_mm=1.0, hertz_n_per_mm15=1.5, wall_n_per_mm=1.2)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7, 8, 9, 10, 16, 17, 25])
def test_np_sum_adds_as_numpy_does(n):
    rng = np.random.default_rng(n)
    for _ in range(500):
        a = rng.normal(size=n) * 10.0 ** rng.integers(-4, 5, size=n)
        assert np_sum(a.tolist()) == float(np.sum(a))


def test_the_law_for_one_travel_is_the_tables_value():
    rng = np.random.default_rng(1)
    travel = np.concatenate([rng.uniform(-1.0, 40.0, 3000), LAW._x[:50], [LAW._x[-1], LAW._x[-1] + 2.0]])
    assert [LAW.force_at(t) for t in travel.tolist()] == LAW.force_n(travel).tolist()
    assert [LAW.stiffness_at(t) for t in travel.tolist()] == LAW.stiffness_n_per_mm(travel).tolist()


def test_the_balance_on_floats_is_the_arrays_balance():
    rng = np.random.default_rng(2)
    for _ in range(300):
        fingers = rng.uniform(-0.5, 3.0, 4)
        thumb = float(rng.uniform(-0.5, 3.0))
        load = float(rng.normal(0.0, 2.0))
        guess = float(rng.uniform(-1.0, 1.0))
        s, ff, ft = balance_normal(LAW, fingers, thumb, load, guess)
        s2, ff2, ft2 = balance_normal_floats(LAW, fingers.tolist(), thumb, load, guess)
        assert (s2, ff2, ft2) == (s, ff.tolist(), ft)


def test_slip_distance_and_shear_force_on_floats_are_the_arrays():
    rng = np.random.default_rng(3)
    for _ in range(300):
        fz = np.where(rng.random(5) < 0.2, 0.0, rng.uniform(0.0, 6.0, 5))
        depth = hertz_depth_mm(fz, 1.5)
        shear = rng.normal(0.0, 0.5, (5, 2)) * (rng.random((5, 1)) < 0.9)
        s_star = slip_distance_floats(fz.tolist(), depth.tolist(), 0.6, 1.7)
        assert s_star == slip_distance_mm(fz, depth, 0.6, 1.7).tolist()
        forces = mindlin_floats([tuple(r) for r in shear.tolist()], fz.tolist(), s_star, 0.6)
        assert [list(f) for f in forces] == mindlin_force_n(shear, fz, depth, 0.6, 1.7).tolist()


def _compare(name: str) -> None:
    reference = np.load(world_scenarios.REFERENCE)
    got = world_scenarios.trajectory(name)
    keys = sorted(k.split("/", 1)[1] for k in reference.files if k.startswith(f"{name}/"))
    assert sorted(got) == keys
    for key in keys:
        np.testing.assert_allclose(got[key], reference[f"{name}/{key}"], rtol=1e-9, atol=1e-9,
                                   err_msg=f"scenario {name}: {key}")


@pytest.mark.parametrize("name", ["step", "drop", "crush"])
def test_the_worlds_trajectories_are_the_numpy_steppings(name):
    _compare(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ramp", "pour", "leader"])
def test_the_worlds_longer_trajectories_are_the_numpy_steppings(name):
    _compare(name)
