"""The world's step on plain floats gives what its numpy stepping gave.

The pieces against their numpy forms on random inputs (to the bit), and six fixed scenarios
(``tests/world_scenarios.py``: a ramp under a proportional hand law, a step, a crush, a slip and
drop, a pour by turning the arm, the bar led about) against the trajectories the numpy stepping
recorded (``tests/data/world_reference.npz``). On the machine that recorded them they agree to the
bit; the tolerance leaves room for another machine's BLAS in the parts still done with numpy.
"""

from __future__ import annotations

import os
import subprocess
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


def _slip_and_shear_on_floats_and_arrays() -> None:
    rng = np.random.default_rng(3)
    for _ in range(300):
        fz = np.where(rng.random(5) < 0.2, 0.0, rng.uniform(0.0, 6.0, 5))
        depth = hertz_depth_mm(fz, 1.5)
        shear = rng.normal(0.0, 0.5, (5, 2)) * (rng.random((5, 1)) < 0.9)
        s_star = slip_distance_floats(fz.tolist(), depth.tolist(), 0.6, 1.7)
        assert s_star == slip_distance_mm(fz, depth, 0.6, 1.7).tolist()
        forces = mindlin_floats([tuple(r) for r in shear.tolist()], fz.tolist(), s_star, 0.6)
        assert [list(f) for f in forces] == mindlin_force_n(shear, fz, depth, 0.6, 1.7).tolist()


def test_slip_distance_and_shear_force_on_floats_are_the_arrays():
    # On a CPU with AVX-512 numpy's array power is its own SIMD code, an ulp or two from the C
    # library's pow that the floats use (and numpy uses elsewhere): the comparison runs in a
    # process with numpy's AVX-512 code turned off, so it is to the bit on every machine.
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_features__ as features
    avx512 = " ".join(k for k, on in features.items() if on and (k.startswith("AVX512") or k == "X86_V4"))
    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES=avx512) if avx512 else dict(os.environ)
    code = "import test_world_stepping as t; t._slip_and_shear_on_floats_and_arrays()"
    done = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).parent, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]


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


def test_the_world_quaternions_are_scipys_rotations_to_the_bit():
    from scipy.spatial.transform import Rotation

    from microtac_farm.sim.world import quaternion as qt

    rng = np.random.default_rng(11)
    for _ in range(2000):
        p, q = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
        pq, qq = tuple(p.as_quat().tolist()), tuple(q.as_quat().tolist())
        assert qt.compose(pq, qq) == tuple((p * q).as_quat().tolist())
        assert qt.inv(pq) == tuple(p.inv().as_quat().tolist())
        assert qt.as_rotvec(pq) == tuple(p.as_rotvec().tolist())
        assert qt.as_matrix(pq) == p.as_matrix().tolist()
        for scale in (1e-6, 1e-4, 1.0):  # both sides of SciPy's small-angle series
            v = (rng.normal(size=3) * scale).tolist()
            small = Rotation.from_rotvec(v)
            assert qt.from_rotvec(v) == tuple(small.as_quat().tolist())
            assert qt.as_rotvec(qt.from_rotvec(v)) == tuple(small.as_rotvec().tolist())
