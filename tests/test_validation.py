"""Bad input raises ValueError naming the level and the field; inputs stay untouched."""

import numpy as np
import pytest

from solver import Level, Options, solve


@pytest.mark.parametrize("level, match", [
    (Level(A_eq=np.ones((2, 3)), b_eq=np.ones(3)), r"level 2.*b_eq.*shape"),
    (Level(A_eq=np.ones((2, 4)), b_eq=np.ones(2)), r"level 2.*A_eq.*4 columns.*n = 3"),
    (Level(A_eq=np.ones((1, 3))), r"level 2.*A_eq and b_eq"),
    (Level(A_eq=[[1.0, np.nan, 0.0]], b_eq=[0.0]), r"level 2.*A_eq.*non-finite"),
    (Level(A_eq=[[1.0, 0.0, 0.0]], b_eq=[np.inf]), r"level 2.*b_eq.*non-finite"),
    (Level(A_in=np.ones((1, 3)), lb=[2.0], ub=[1.0]), r"level 2.*lb > ub at row 0"),
    (Level(A_in=np.ones((1, 3)), lb=[np.nan]), r"level 2.*lb.*NaN"),
    (Level(A_in=np.ones((1, 3)), lb=[np.inf]), r"level 2.*lb = \+inf"),
    (Level(A_in=np.ones((2, 3)), ub=[1.0]), r"level 2.*ub.*shape"),
    (Level(lb=[1.0]), r"level 2.*without A_in"),
    (Level(x_lb=[0.0, 1.0, 2.0], x_ub=[1.0, 0.5, 3.0]), r"level 2.*x_lb > x_ub for variable 1"),
    (Level(x_lb=[0.0, 1.0]), r"level 2.*x_lb.*shape"),
    (Level(A_eq=[["a", "b", "c"]], b_eq=[0.0]), r"level 2.*A_eq.*not numeric"),
    (Level(A_eq=np.ones((1, 3)), b_eq=[1.0], name="hands"), None),
])
def test_bad_input_names_level_and_field(level, match):
    good = Level(A_eq=np.eye(3), b_eq=np.zeros(3), name="first")
    if match is None:
        # the valid control: level 1 fixes x = 0, so "hands" (sum x = 1) stays 1 short
        res = solve([good, level])
        assert res.success and [lv.name for lv in res.levels] == ["first", "hands"]
        np.testing.assert_array_equal(res.x, np.zeros(3))
        assert res.levels[0].f == 0.0 and res.levels[1].f == pytest.approx(1.0, abs=1e-14)
        assert res.levels[1].method == "skipped"  # no variable left
        return
    with pytest.raises(ValueError, match=match):
        solve([good, level])


def test_level_name_in_message():
    with pytest.raises(ValueError, match=r"level 1 \('feet'\), field b_eq"):
        solve([Level(A_eq=np.eye(2), b_eq=[1.0], name="feet")])


def test_wrong_n_between_levels():
    with pytest.raises(ValueError, match="level 2.*3 columns.*n = 2"):
        solve([Level(A_eq=np.eye(2), b_eq=np.zeros(2)), Level(A_in=np.ones((1, 3)), ub=[1.0])])
    with pytest.raises(ValueError, match="level 1.*2 columns.*n = 4"):
        solve([Level(A_eq=np.eye(2), b_eq=np.zeros(2))], n=4)


def test_not_a_level_and_bad_method_and_options():
    with pytest.raises(ValueError, match="level 1: expected solver.Level"):
        solve([{"A_eq": np.eye(2)}])
    with pytest.raises(ValueError, match="unknown method 'qp'"):
        solve([], method="qp")
    with pytest.raises(ValueError, match="max_iter"):
        Options(max_iter=0)
    with pytest.raises(ValueError, match="fraction_to_boundary"):
        Options(fraction_to_boundary=1.0)
    with pytest.raises(ValueError, match="options must be solver.Options"):
        solve([], options={"max_iter": 3})


def test_inputs_not_modified():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((4, 5))
    b = rng.standard_normal(4)
    C = rng.standard_normal((3, 5))
    lo, up = -np.ones(3), np.ones(3)
    xl, xu = -np.full(5, 0.1), np.full(5, 0.1)
    copies = [a.copy() for a in (A, b, C, lo, up, xl, xu)]
    levels = [Level(A_in=C, lb=lo, ub=up, x_lb=xl, x_ub=xu), Level(A_eq=A, b_eq=b)]
    for m in ["auto", "nf", "ls", "snf"]:
        solve(levels, method=m, options=Options(multipliers=True))
    for orig, arr in zip(copies, (A, b, C, lo, up, xl, xu)):
        np.testing.assert_array_equal(orig, arr)


def test_lists_and_vectors_accepted():
    res = solve([Level(A_eq=[1.0, 1.0], b_eq=2.0), Level(A_in=[[1.0, -1.0]], lb=[0.5])])
    assert res.x.shape == (2,)
    assert res.levels[0].f == pytest.approx(0.0, abs=1e-14)


def test_deterministic():
    rng = np.random.default_rng(5)
    levels = [Level(A_in=rng.standard_normal((10, 6)), lb=-np.ones(10), ub=np.ones(10)),
              Level(A_eq=rng.standard_normal((3, 6)), b_eq=5 * rng.standard_normal(3))]
    a, b = solve(levels), solve(levels)
    np.testing.assert_array_equal(a.x, b.x)
