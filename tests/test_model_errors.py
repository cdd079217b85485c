"""Every misuse of hlsp_model raises a clear exception that names the culprit."""

import casadi as ca
import numpy as np
import pytest

import hlsp_model as hm


@pytest.fixture()
def h():
    h = hm.Hierarchy()
    h.variable("q", 3)
    h.parameter("target", 2)
    return h


def q_of(h):
    return h.variables[0].symbol


def target_of(h):
    return h.parameters[0].symbol


@pytest.fixture(scope="module")
def prob():
    h = hm.Hierarchy()
    q = h.variable("q", 2)
    target = h.parameter("target", 2)
    h.parameter("gains", (2, 3))
    h.add_level(ca.sqrt(q) == target, name="reach")       # NaN for q < 0
    h.add_level(q[0] <= 1, name="limit")
    return h.compile()


GOOD = {"target": np.zeros(2), "gains": np.zeros((2, 3))}


# --------------------------------------------------------------------------- parameters

def test_unknown_parameter(prob):
    with pytest.raises(ValueError, match="unknown parameter 'tagret'"):
        prob.linearize(np.ones(2), {**GOOD, "tagret": [1.0, 2.0]})


def test_missing_parameter(prob):
    with pytest.raises(ValueError, match="missing parameter 'gains'"):
        prob.linearize(np.ones(2), {"target": [1.0, 2.0]})
    with pytest.raises(ValueError, match="missing parameter 'target'"):
        prob.linearize(np.ones(2))


def test_wrong_parameter_shape(prob):
    with pytest.raises(ValueError, match=r"parameter 'target': expected shape \(2,\), got \(3,\)"):
        prob.linearize(np.ones(2), {**GOOD, "target": [1.0, 2.0, 3.0]})
    with pytest.raises(ValueError,
                       match=r"parameter 'gains': expected shape \(2, 3\), got \(3, 2\)"):
        prob.linearize(np.ones(2), {**GOOD, "gains": np.zeros((3, 2))})


def test_parameter_accepted_shapes(prob):
    for target in ([1.0, 2.0], np.array([[1.0], [2.0]])):
        prob.linearize(np.ones(2), {**GOOD, "target": target})


def test_nan_or_non_numeric_parameter(prob):
    with pytest.raises(ValueError, match="parameter 'target': contains NaN"):
        prob.linearize(np.ones(2), {**GOOD, "target": [np.nan, 1.0]})
    with pytest.raises(TypeError, match="parameter 'target'"):
        prob.linearize(np.ones(2), {**GOOD, "target": ["a", "b"]})
    with pytest.raises(TypeError, match="params must be a dict"):
        prob.linearize(np.ones(2), [1.0, 2.0])


def test_wrong_u(prob):
    with pytest.raises(ValueError, match=r"u: expected shape \(2,\)"):
        prob.linearize(np.ones(3), GOOD)
    with pytest.raises(ValueError, match=r"u: NaN at index 1 \(q\[1\]\)"):
        prob.linearize(np.array([1.0, np.nan]), GOOD)
    with pytest.raises(ValueError, match=r"dx: expected shape \(2,\)"):
        prob.integrate(np.ones(2), np.ones(3))


def test_nan_at_evaluation_names_level_and_row(prob):
    with pytest.raises(ValueError, match=r"nan in level 1 \('reach'\): equality row 1 "
                                         r"\(element 1\), Jacobian entry d/d q\[1\]"):
        prob.linearize(np.array([1.0, -1.0]), GOOD)


def test_nan_in_a_bound_names_level():
    h = hm.Hierarchy()
    q = h.variable("q", 2)
    lo = h.parameter("lo")
    h.add_level(q[0] * q[1] == 1, name="product")
    h.add_level(q[1] >= ca.sqrt(lo), name="floor")
    prob = h.compile()
    with pytest.raises(ValueError,
                       match=r"nan in level 2 \('floor'\): variable-bound row 0, bound"):
        prob.linearize(np.ones(2), {"lo": -1.0})


def test_nan_in_a_value_names_level_and_row():
    h = hm.Hierarchy()
    q = h.variable("q", 2)
    p = h.parameter("p")
    h.add_level([q[1] == 0, q[0] == ca.sqrt(p)], name="aim")
    prob = h.compile()
    with pytest.raises(ValueError, match=r"nan in level 1 \('aim'\): equality row 1 "
                                         r"\(constraint 2\), value;"):
        prob.linearize(np.ones(2), {"p": -1.0})


def test_non_finite_jacobian_only():
    h = hm.Hierarchy()
    q = h.variable("q", 2)
    h.add_level(q[1] == 0, name="first")
    h.add_level(ca.sqrt(q[0] + q[1]) == 1.0, name="root")   # value 0, derivative inf at 0
    prob = h.compile()
    with pytest.raises(ValueError, match=r"inf in level 2 \('root'\): equality row 0, "
                                         r"Jacobian entry d/d q\[0\];"):
        prob.linearize(np.zeros(2))


# --------------------------------------------------------------------------- constraints

def test_constraint_without_variables(h):
    with pytest.raises(ValueError, match=r"level 1 \('aim'\).*does not depend on any variable"):
        h.add_level(target_of(h) == 1.0, name="aim")
    with pytest.raises(ValueError, match=r"'const'.*does not depend on any variable"):
        h.add_level(ca.SX(2.0) <= 3.0, name="const")
    with pytest.raises(ValueError, match=r"'dm'.*does not depend on any variable"):
        h.add_level(ca.DM(2.0) <= 3.0, name="dm")
    with pytest.raises(ValueError, match=r"\('partly'\), element 1: .*does not depend"):
        q = q_of(h)
        h.add_level(ca.vertcat(q[0], target_of(h)[0]) == 0, name="partly")


def test_not_a_comparison(h):
    q = q_of(h)
    with pytest.raises(TypeError, match=r"level 1 \('sum'\).*is not a comparison"):
        h.add_level(q[0] + q[1], name="sum")
    with pytest.raises(TypeError, match=r"'bool'.*Python bool"):
        h.add_level(1.0 <= 2.0, name="bool")
    with pytest.raises(TypeError, match=r"'text'.*got str"):
        h.add_level("q <= 1", name="text")
    with pytest.raises(TypeError, match=r"'ne'.*!= is not supported"):
        h.add_level(q[0] != 1, name="ne")
    with pytest.raises(ValueError, match=r"'empty'.*no constraints"):
        h.add_level([], name="empty")


def test_chained_comparison_points_to_bounded(h):
    q = q_of(h)
    with pytest.raises(hm.ChainedComparisonError, match="bounded"):
        h.add_level(-1.0 <= q[0] <= 1.0, name="scalar chain")
    with pytest.raises(hm.ChainedComparisonError, match="bounded"):
        h.add_level(-1.0 <= q <= 1.0, name="vector chain")
    # still a RuntimeError (what CasADi raised before) and a TypeError
    with pytest.raises(RuntimeError):
        bool(q[0] <= 1.0)
    with pytest.raises(hm.ChainedComparisonError, match=r"level 1 \('nested'\).*bounded"):
        h.add_level((-1.0 <= q) <= 1.0, name="nested")
    with pytest.raises(hm.ChainedComparisonError, match=r"'inside'.*pass the expression alone"):
        h.add_level(hm.bounded(-1.0, q <= 2, 1.0), name="inside")
    # the truth value of other symbolic expressions keeps CasADi's error
    with pytest.raises(RuntimeError) as err:
        bool(q[0] + 1)
    assert not isinstance(err.value, hm.ChainedComparisonError)


def test_unknown_symbol(h):
    z = ca.SX.sym("z")
    with pytest.raises(ValueError, match=r"level 1 \('foreign'\).*symbol 'z'"):
        h.add_level(q_of(h)[0] + z == 0, name="foreign")
    other = hm.Hierarchy()
    q2 = other.variable("q", 3)                       # same name, another hierarchy
    with pytest.raises(ValueError, match=r"'other hierarchy'.*symbol 'q_0'"):
        h.add_level(q2[0] == 0, name="other hierarchy")


def test_bounded_misuse(h):
    q = q_of(h)
    with pytest.raises(ValueError, match=r"'swapped'.*lower bound 2 > upper bound 1"):
        h.add_level(hm.bounded(2.0, q, 1.0), name="swapped")
    with pytest.raises(ValueError, match=r"'moving'.*must not depend on the variables"):
        h.add_level(hm.bounded(q[1], q[0], 1.0), name="moving")
    with pytest.raises(ValueError, match=r"'sizes'.*lower bound: has 2 elements"):
        h.add_level(hm.bounded([0.0, 1.0], q, 2.0), name="sizes")
    with pytest.raises(ValueError, match=r"'nan'.*NaN"):
        h.add_level(hm.bounded(np.nan, q, 2.0), name="nan")
    with pytest.raises(ValueError, match=r"'inf target'.*finite"):
        h.add_level(q[0] == np.inf, name="inf target")


def test_bad_weights(h):
    q = q_of(h)
    with pytest.raises(ValueError,
                       match=r"level 1 \('w'\): weights has shape \(2,\), the level has 3"):
        h.add_level(q == 0, name="w", weights=[1.0, 2.0])
    with pytest.raises(ValueError, match=r"\('w'\): weight of row 1 is -1.0"):
        h.add_level(q == 0, name="w", weights=[1.0, -1.0, 1.0])


# --------------------------------------------------------------------------- MX

def test_mx_is_converted_when_its_symbols_match(h):
    qm = ca.MX.sym("q", 3)
    tm = ca.MX.sym("target", 2)
    h.add_level(ca.vertcat(ca.sin(qm[0]), qm[1] * qm[2]) == tm, name="mx")
    h.add_level(hm.bounded(-1.0, ca.cos(qm), 1.0), name="mx bounded")
    prob = h.compile()
    u = np.array([0.3, 2.0, -1.0])
    lvl = prob.linearize(u, {"target": [0.1, 0.2]})[0]
    np.testing.assert_allclose(lvl.A_eq, [[np.cos(0.3), 0, 0], [0, -1.0, 2.0]], rtol=1e-14)


def test_mx_that_cannot_be_used(h):
    with pytest.raises(TypeError, match=r"level 1 \('mx foreign'\).*symbol 'w'"):
        h.add_level(ca.MX.sym("w") <= 1, name="mx foreign")
    with pytest.raises(TypeError, match=r"'mx shape'.*shape"):
        h.add_level(ca.MX.sym("q", 2) <= 1, name="mx shape")


def test_mx_that_cannot_be_expanded(h, monkeypatch):
    """CasADi 3.8 expands nearly everything (calls become SX call nodes); older ones do not."""
    def refuse(self):
        raise RuntimeError("Function::expand: not defined for this node")

    monkeypatch.setattr(ca.Function, "expand", refuse)
    with pytest.raises(TypeError, match=r"'mx op'.*cannot be converted to SX .*not defined"):
        h.add_level(ca.sin(ca.MX.sym("q", 3)) <= 1, name="mx op")


# --------------------------------------------------------------------------- declarations

def test_declaration_errors(h):
    with pytest.raises(ValueError, match="'q' is already used"):
        h.variable("q", 2)
    with pytest.raises(ValueError, match="'target' is already used"):
        h.variable("target", 2)
    with pytest.raises(ValueError, match="size must be a positive integer"):
        h.variable("v", 0)
    with pytest.raises(ValueError, match="identifier"):
        h.parameter("not a name", 2)
    with pytest.raises(ValueError, match=r"variable 'r': tangent size 1 != size 2 needs"):
        h.variable("r", 2, tangent=1)
    with pytest.raises(ValueError, match=r"variable 'r2': integrate\(q, dv\) returned shape"):
        h.variable("r2", 2, tangent=1, integrate=lambda q, dv: dv)
    with pytest.raises(TypeError, match=r"variable 'r3': integrate\(q, dv\) failed"):
        h.variable("r3", 2, tangent=1, integrate=lambda q, dv: q @ q @ q)
    with pytest.raises(ValueError, match="codegen must be"):
        h.compile(codegen="yes")
    with pytest.raises(ValueError, match="no variables"):
        hm.Hierarchy().compile()
