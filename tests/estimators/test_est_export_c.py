"""The classical estimators' one-sample step exported to C99 (:mod:`estimators.export_c`).

Every classical estimator is exported, compiled with ``cc -std=c99 -O2 -Wall -Werror
-ffp-contract=off`` (no warning allowed in the generated code) and run through its driver on
the reference DLC records at 30 and 70 km/h (mu 1.0, the session fixture ``reference_dlc``) and
on the stream that exercises every branch of the step (``batch_streams.everything``: rest,
reverse, NaN/inf bursts, guard rejections, gaps split into sub-steps). The driver's output rows
are compared with the Python estimator's, entry by entry.

Measured on this commit (x86-64, gcc): the C outputs equal Python's bit for bit for all seven
estimators, every output entry, on all three streams: max |vy_C - vy_Python| = 0.0 m/s (the
bound below is 1e-9 m/s).

The compiles start first and run beside the DLC simulation. Alone this module took 119 s on
the two shared cores at load ~3.5, ~95 s of it the session fixture's simulation of the three DLC
records, which a full run shares with the other DLC tests; this module's own cost (seven
exports, their compiles, the tests) is about 30 s.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import estimators
from estimators.export_c import (
    HEAP_FUNCTIONS,
    element_names,
    export_c,
    header_layouts,
    header_names,
    heap_calls,
    layout_macros,
    sample_layout,
)
from tests.estimators.batch_streams import everything

CLASSICAL = ("kinematic", "luenberger", "sliding_mode", "ekf", "ukf", "linear_kf", "ekf_mu")
CC = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
FLAGS = ("-std=c99", "-O2", "-Wall", "-Werror", "-ffp-contract=off")
VY_BOUND_M_S = 1e-9
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler found")


class Builds:
    """The exports of every classical estimator, compiled in the background (started at once)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.est, self.export, self._procs, self._done = {}, {}, {}, {}
        for name in CLASSICAL:
            est = estimators.make(name)
            ex = export_c(est, name)
            folder = root / name
            folder.mkdir()
            for fname, text in ex.files.items():
                (folder / fname).write_text(text)
            self.est[name], self.export[name] = est, ex
            if CC is not None:
                flags = " ".join(FLAGS)
                script = (f"{CC} {flags} -c {name}_casadi.c && {CC} {flags} -c {name}.c && "
                          f"{CC} {flags} -c main.c && "
                          f"{CC} -o {name} main.o {name}.o {name}_casadi.o -lm")
                self._procs[name] = subprocess.Popen(
                    ["sh", "-c", script], cwd=folder, stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT, text=True)

    def binary(self, name: str) -> Path:
        """The driver of ``name``, once compiled (the compiler's messages on failure)."""
        if name not in self._done:
            proc = self._procs[name]
            output, _ = proc.communicate()
            self._done[name] = (proc.returncode, output)
        rc, output = self._done[name]
        assert rc == 0, f"{name}: compile failed:\n{output}"
        return self.root / name / name


@pytest.fixture(scope="session")
def c_builds(tmp_path_factory) -> Builds:
    return Builds(tmp_path_factory.mktemp("c_export"))


def run_driver(binary: Path, frame: pd.DataFrame, *args: str) -> pd.DataFrame:
    """The driver's CSV output on ``frame`` (written so that every double parses back)."""
    proc = subprocess.run([str(binary), *args], input=frame.to_csv(index=False,
                          float_format="%.17g"), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return pd.read_csv(io.StringIO(proc.stdout))


def streams(reference_dlc) -> dict[str, pd.DataFrame]:
    return {"dlc_30kmh": reference_dlc.stream(0), "dlc_70kmh": reference_dlc.stream(2),
            "everything": everything()}


@needs_cc
@pytest.mark.parametrize("name", CLASSICAL)
def test_c_step_equals_the_python_run(c_builds, reference_dlc, name):
    """Measured: max |vy_C - vy_Python| = 0.0 m/s for every estimator (bit for bit)."""
    binary = c_builds.binary(name)
    est = c_builds.est[name]
    channels = list(est.required_channels)
    out_names = element_names(est.out_layout, {"y": list(est.outputs)})
    for label, st in streams(reference_dlc).items():
        c_out = run_driver(binary, st[["t", *channels]])
        assert list(c_out.columns) == ["t", *out_names]
        run = est.run(st)
        dvy = np.abs(c_out["vy"].to_numpy() - run["vy"].to_numpy())
        assert dvy.max() <= VY_BOUND_M_S, f"{name} on {label}: max |dvy| {dvy.max()}"
        # Every entry of the output row (flags, NIS, ...), against the compiled Python step.
        est.reset()
        outs = est._advance_many(st["t"].to_numpy(), st[channels].to_numpy(float))
        got = c_out[out_names].to_numpy()
        np.testing.assert_array_equal(np.isnan(got), np.isnan(outs))
        np.testing.assert_allclose(got, outs, rtol=0, atol=1e-9, equal_nan=True,
                                   err_msg=f"{name} on {label}")


@needs_cc
@pytest.mark.parametrize("name", ["ekf", "luenberger"])
def test_rows_entry_point_equals_the_compiled_scan(c_builds, name):
    """The row entry point on Python's own rows (sub-steps included) gives Python's outputs."""
    binary = c_builds.binary(name)
    est = c_builds.est[name]
    st = everything()
    est.reset()
    t, z = st["t"].to_numpy(), st[list(est.required_channels)].to_numpy(float)
    rows, own = est._rows(t, z, 0.0)
    assert len(rows) > len(own)  # the stream's gaps became sub-steps
    _, outs = est._scan()(est.carry_, rows, est.consts_)
    row_names = element_names(est.row_layout, {
        "value": [f"value_{c}" for c in est.required_channels],
        "ok": [f"ok_{c}" for c in est.required_channels]})
    c_out = run_driver(binary, pd.DataFrame(rows, columns=row_names), "--rows")
    np.testing.assert_array_equal(c_out.iloc[:, 1:].to_numpy(), outs)


@needs_cc
def test_bench_mode_reports_microseconds_per_step(c_builds):
    binary = c_builds.binary("kinematic")
    st = everything()[["t", "ay", "yaw_rate", "vx"]]
    proc = subprocess.run([str(binary), "--bench", "2"], input=st.to_csv(
        index=False, float_format="%.17g"), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert f"2 passes x {len(st)} samples" in proc.stdout and "us/step" in proc.stdout


@needs_cc
def test_driver_refuses_bad_input(c_builds):
    binary = c_builds.binary("kinematic")
    cases = {"t,ay,vx,yaw_rate\n0,0,0,0\n": "expected yaw_rate",  # columns out of order
             "t,ay,yaw_rate,vx\n0,0,x,0\n": "line 2",
             "t,ay,yaw_rate,vx\n1,0,0,0\n0.5,0,0,0\n": "not after the last"}
    for text, message in cases.items():
        proc = subprocess.run([str(binary)], input=text, capture_output=True, text=True)
        assert proc.returncode != 0 and message in proc.stderr, (text, proc.stderr)
    # A missing reading (empty field, nan) is "no measurement", not an error.
    proc = subprocess.run([str(binary)], input="t,ay,yaw_rate,vx\n0,,nan,10\n0.005,1,0,10\n",
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def _layout_mismatches(header: str, est, name: str) -> list[str]:
    """Where the header's layouts and names disagree with the estimator's (empty: none)."""
    expected = {"SAMPLE": sample_layout(tuple(est.required_channels)), "ROW": est.row_layout,
                "OUT": est.out_layout, "CARRY": est.carry_layout()}
    found = header_layouts(header, name)
    bad = [f"{infix}: header {found[infix]} != {layout_macros(lay)}"
           for infix, lay in expected.items() if found[infix] != layout_macros(lay)]
    names = {"sample": ["t", *est.required_channels],
             "out": element_names(est.out_layout, {"y": list(est.outputs)})}
    bad += [f"{which} names: {header_names(header, name, which)} != {want}"
            for which, want in names.items() if header_names(header, name, which) != want]
    return bad


@pytest.mark.parametrize("name", ["kinematic", "luenberger", "ekf", "ekf_mu"])
def test_header_layouts_are_the_estimators(c_builds, name):
    est, ex = c_builds.est[name], c_builds.export[name]
    header = ex.files[f"{name}.h"]
    assert _layout_mismatches(header, est, name) == []
    # The check sees a moved field and a renamed output.
    moved = header.replace(f"#define {name.upper()}_OUT_FLAGGED {est.out_layout.index('flagged')} ",
                           f"#define {name.upper()}_OUT_FLAGGED 99 ")
    assert moved != header and _layout_mismatches(moved, est, name)
    renamed = header.replace(" *   [0] vy ", " *   [0] v_y ", 1)
    assert renamed != header and _layout_mismatches(renamed, est, name)
    # The driver's names (the C arrays) are the header's.
    assert all(f'"{n}"' in ex.files[f"{name}.c"] for n in header_names(header, name, "out"))


def test_generated_sources_allocate_nothing(c_builds):
    for name, ex in c_builds.export.items():
        for fname, text in ex.files.items():
            if fname.endswith((".c", ".h")):
                assert heap_calls(text) == [], f"{name}/{fname}"
    assert heap_calls("/* free() */ x = malloc (3);") == ["malloc"]  # the scan itself works


@needs_cc
@pytest.mark.skipif(shutil.which("nm") is None, reason="no nm")
def test_objects_import_no_allocator(c_builds):
    for name in CLASSICAL:
        c_builds.binary(name)  # compiled: the objects exist
        for obj in (f"{name}.o", f"{name}_casadi.o", "main.o"):
            undefined = subprocess.run(["nm", "-u", str(c_builds.root / name / obj)],
                                       capture_output=True, text=True, check=True).stdout
            symbols = {line.split()[-1].split("@")[0] for line in undefined.splitlines()
                       if line.strip()}
            assert not symbols & set(HEAP_FUNCTIONS), (name, obj, symbols)


# --- the command line ------------------------------------------------------------------------
runner = CliRunner()


def test_cli_exports_ekf(tmp_path):
    from study.cli import app

    out = tmp_path / "ekf_c"
    res = runner.invoke(app, ["export", "ekf", "--format", "c", "--out", str(out)])
    assert res.exit_code == 0, res.output
    files = {"ekf.c", "ekf.h", "ekf_casadi.c", "ekf_casadi.h", "main.c", "README.txt",
             "study_run.json"}
    assert {p.name for p in out.iterdir()} == files
    manifest = json.loads((out / "study_run.json").read_text())
    assert manifest["kind"] == "c-export" and manifest["estimator"] == "ekf"
    assert manifest["params"]["vehicle"] == "'sedan_d'"  # the reference study's vehicle file
    assert "cc -std=c99 -O2" in (out / "README.txt").read_text()
    # Ours of the same kind: rewritten; another estimator's files replace the old ones, a
    # file of the user's stays.
    (out / "notes.txt").write_text("mine")
    res = runner.invoke(app, ["export", "kinematic", "--format", "c", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert {p.name for p in out.iterdir()} == {
        "kinematic.c", "kinematic.h", "kinematic_casadi.c", "kinematic_casadi.h", "main.c",
        "README.txt", "study_run.json", "notes.txt"}


def test_cli_export_errors(tmp_path):
    from study.cli import app

    def error(*args: str) -> str:
        res = runner.invoke(app, ["export", *args])
        assert res.exit_code == 2, res.output
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:"), res.output
        return lines[0]

    out = str(tmp_path / "x")
    for name in ("nope", "lstm"):
        line = error(name, "--format", "c", "--out", out)
        assert repr(name) in line
        assert "known classical estimators: ekf, ekf_mu" in line and "kinematic" in line
        assert "lstm" not in line.split("known classical estimators:")[1]
    assert "known formats: onnx, c" in error("ekf", "--format", "fortran", "--out", out)
    assert "--format c" in error("lstm", "--out", str(tmp_path / "a.onnx"), "--study",
                                 "reference")
    user = tmp_path / "user"
    user.mkdir()
    (user / "data.csv").write_text("1")
    assert "not empty" in error("ekf", "--format", "c", "--out", str(user))
    assert "study output folder" not in error("ekf", "--format", "c", "--out", str(user))
    study_dir = tmp_path / "study"
    study_dir.mkdir()
    (study_dir / "study_run.json").write_text(json.dumps({"kind": "study"}))
    assert "not a C export folder" in error("ekf", "--format", "c", "--out", str(study_dir))
    assert "unknown" in error("ekf", "--format", "c", "--out", out, "--study", "nope")
    assert not (tmp_path / "x").exists()
