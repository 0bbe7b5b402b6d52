"""The compiled loop of :func:`estimators.codegen.compiled_scan` and its library cache.

The loop is checked against closed forms (a running sum, a geometric decay); the cache against
what happens to it in practice: a damaged entry (rebuilt, never fatal), several processes
compiling the same library at once (each gets a good one), no compiler (the CasADi fallback,
same numbers).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from estimators import codegen


def decay_step(name: str) -> ca.Function:
    """carry (s, k) -> (s * a + row, k + 1); out = s after the row. ``a`` is the constant."""
    carry, row, a = ca.SX.sym("carry", 2), ca.SX.sym("row", 1), ca.SX.sym("a", 1)
    s_next = carry[0] * a + row
    return ca.Function(name, [carry, row, a], [ca.vertcat(s_next, carry[1] + 1), s_next])


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LVT_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(codegen, "_SCANS", {})
    return tmp_path / "casadi"


def test_scan_is_the_recurrence(fresh_cache):
    scan = codegen.compiled_scan(decay_step("scan_decay"))
    assert scan.backend == "c"
    rows = np.arange(1.0, 7.0)
    carry, outs = scan(np.array([2.0, 0.0]), rows[:, None], np.array([0.5]))
    expected, s = [], 2.0
    for r in rows:  # s_k = a s_{k-1} + r_k
        s = 0.5 * s + r
        expected.append(s)
    np.testing.assert_array_equal(outs[:, 0], expected)
    np.testing.assert_array_equal(carry, [expected[-1], len(rows)])
    # With a = 1 it is a running sum: the closed form.
    _, outs = scan(np.zeros(2), rows[:, None], np.array([1.0]))
    np.testing.assert_array_equal(outs[:, 0], np.cumsum(rows))
    # No rows: the carry comes back unchanged.
    carry, outs = scan(np.array([3.0, 4.0]), np.zeros((0, 1)), np.array([1.0]))
    assert outs.shape == (0, 1)
    np.testing.assert_array_equal(carry, [3.0, 4.0])


def test_fallback_without_compiler(fresh_cache, monkeypatch):
    rows = np.linspace(-1.0, 1.0, 9)[:, None]
    compiled = codegen.compiled_scan(decay_step("scan_fallback"))(np.ones(2), rows, [0.9])
    monkeypatch.setenv("LVT_NO_CODEGEN", "1")
    scan = codegen.compiled_scan(decay_step("scan_fallback"))
    assert scan.backend == "casadi"
    fallback = scan(np.ones(2), rows, [0.9])
    for a, b in zip(compiled, fallback, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)


_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    sys.path.insert(0, sys.argv[1])
    from tests.estimators.test_est_codegen_scan import decay_step
    from estimators import codegen
    scan = codegen.compiled_scan(decay_step(sys.argv[2]))
    _, outs = scan(np.zeros(2), np.ones((4, 1)), [1.0])
    assert scan.backend == "c", scan.backend
    assert outs[:, 0].tolist() == [1.0, 2.0, 3.0, 4.0], outs
""")


def in_processes(name: str, cache: Path, n: int = 1) -> None:
    """Compile and check ``decay_step(name)`` in ``n`` fresh processes at once.

    (A library this process has loaded must not be damaged in place: it is mapped.)
    """
    root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "LVT_CACHE_DIR": str(cache.parent)}
    procs = [subprocess.Popen([sys.executable, "-c", _SCRIPT, root, name], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for _ in range(n)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()


def test_damaged_cache_entry_is_rebuilt(fresh_cache, monkeypatch):
    in_processes("scan_damaged", fresh_cache)
    (lib,) = fresh_cache.glob("scan_damaged_scan_*.so")
    lib.write_bytes(b"not a shared library")  # e.g. a disk that filled up mid-write
    scan = codegen.compiled_scan(decay_step("scan_damaged"))
    assert scan.backend == "c"
    _, outs = scan(np.zeros(2), np.ones((3, 1)), [1.0])
    np.testing.assert_array_equal(outs[:, 0], [1.0, 2.0, 3.0])
    assert lib.read_bytes()[:4] == b"\x7fELF"


def test_damaged_entry_and_no_working_compiler_fall_back(fresh_cache, monkeypatch):
    in_processes("scan_nocc", fresh_cache)
    (lib,) = fresh_cache.glob("scan_nocc_scan_*.so")
    lib.write_bytes(b"\0" * 64)
    # The rebuild fails too (a broken compiler; the cache key is per compiler, so the
    # build step is made to fail rather than the compiler swapped).
    monkeypatch.setattr(codegen, "_compile_to", lambda *args: False)
    scan = codegen.compiled_scan(decay_step("scan_nocc"))
    assert scan.backend == "casadi"  # never fatal
    _, outs = scan(np.zeros(2), np.ones((2, 1)), [1.0])
    np.testing.assert_array_equal(outs[:, 0], [1.0, 2.0])


def test_concurrent_processes_share_one_cache(fresh_cache):
    in_processes("scan_concurrent", fresh_cache, n=3)
    assert len(list(fresh_cache.glob("scan_concurrent_scan_*.so"))) == 1
    assert not list(fresh_cache.glob("*.tmp"))  # no half-written files left behind


def test_step_must_map_carry_to_carry():
    carry, row = ca.SX.sym("carry", 2), ca.SX.sym("row", 1)
    bad = ca.Function("bad", [carry, row, ca.SX.sym("c")], [carry[0], row])
    with pytest.raises(ValueError, match="carry_next the size of carry"):
        codegen.compiled_scan(bad)
