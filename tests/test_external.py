"""Problems from other projects' test suites (shared/external), read in place.

SOTH's humanoid stack and unit tests, LexLS's test problem and Maros-Meszaros QPs
turned into 2-level HLSPs; every level's f_k within 1e-6 (1 + f_k) of the stored
reference. The folder is not part of this repository: the tests skip when it is absent.
"""

from pathlib import Path

import pytest

from oracle import assert_lex_equal
from solver import solve
from solver.io import read_case, read_solution

EXTERNAL = Path(__file__).resolve().parents[2] / "shared" / "external"
CASES = sorted(p.name[: -len(".hlsp.txt")] for p in EXTERNAL.glob("*.hlsp.txt")) if EXTERNAL.is_dir() else []

#: not yet solved within the default cap of 20 Newton iterations per level: the
#: feasibility level of these badly scaled Maros-Meszaros QPs converges too slowly
#: (DUALC1's second level needs 26 iterations).
NOT_YET = {"ext_mm_dualc1", "ext_mm_qpcboei1", "ext_mm_qpcboei2", "ext_mm_qpcstair", "ext_mm_qstair"}


def test_external_folder_present():
    if not EXTERNAL.is_dir():
        pytest.skip(f"{EXTERNAL} is absent (it lives beside the repository, in shared/)")
    assert len(CASES) == 39


PARAMS = [pytest.param(c, marks=pytest.mark.xfail(strict=True, reason="does not converge within the cap yet"))
          if c in NOT_YET else c for c in CASES] or ["<none>"]


@pytest.mark.parametrize("method", ["auto", "nf", "ls"])
@pytest.mark.parametrize("case", PARAMS)
def test_external_case(case, method):
    if not CASES:
        pytest.skip(f"{EXTERNAL} is absent (it lives beside the repository, in shared/)")
    c = read_case(EXTERNAL / f"{case}.hlsp.txt")
    ref = read_solution(EXTERNAL / f"{case}.exact.txt")
    res = solve(c.levels, method=method, n=c.n)
    assert_lex_equal(res.f, ref.f, 1e-6, f"{case} {method}")
