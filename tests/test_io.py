"""The case text format: reading, writing, round trips and malformed files."""

from pathlib import Path

import numpy as np
import pytest

from solver import Level, solve
from solver.io import read_case, read_solution, write_case

DATA = Path(__file__).parent / "data"


def test_read_case_and_solution():
    c = read_case(DATA / "c_mixnp_n20_p3_s1.hlsp.txt")
    assert c.name == "c_mixnp_n20_p3_s1" and c.n == 20 and len(c.levels) == 3
    assert c.levels[0].n_in == 25 and c.levels[1].n_eq == 11
    ex = read_solution(DATA / "c_mixnp_n20_p3_s1.exact.txt")
    assert ex.kind == "HLSP_EXACT" and ex.x.shape == (20,) and ex.f.shape == (3,)
    ref = read_solution(DATA / "c_mixnp_n20_p3_s1.ref.txt")
    assert ref.kind == "NIPM_REF_RESULT" and int(ref.fields["iter_total"]) == 14


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    levels = [Level(A_in=rng.standard_normal((3, 4)), lb=[-1.0, -np.inf, 0.0], ub=[1.0, 2.0, np.inf],
                    x_lb=[-1.0, -np.inf, -2.0, -3.0], x_ub=[1.0, np.inf, 2.0, 3.0]),
              Level(A_eq=rng.standard_normal((2, 4)), b_eq=rng.standard_normal(2))]
    path = tmp_path / "x.hlsp.txt"
    write_case(path, levels, name="roundtrip")
    c = read_case(path)
    assert c.name == "roundtrip" and c.n == 4
    assert c.levels[0].n_in == 3 + 3  # variable 1 has no finite bound
    np.testing.assert_array_equal(c.levels[1].A_eq, levels[1].A_eq)  # repr() is exact
    np.testing.assert_allclose(solve(c.levels).f, solve(levels).f, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("text, match", [
    ("level 1 0 0\nend\n", "not an HLSP case file|'level' before 'n'"),
    ("HLSP 1\nn 2\np 1\nlevel 1 1 0\nE 1 2\nend\n", r":5: expected an E row with 3 numbers"),
    ("HLSP 1\nn 2\np 2\nlevel 1 0 0\nend\n", "declares p = 2 but holds 1"),
    ("HLSP 1\nn 2\nbogus 3\n", "unknown record 'bogus'"),
    ("HLSP 1\nn 1\np 1\nlevel 1 0 1\nI 1 2 1\nend\n", "lb > ub"),
])
def test_malformed_files(tmp_path, text, match):
    path = tmp_path / "bad.hlsp.txt"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_case(path)
