"""Property-based campaign over the CLI's main options (issue 21): bad values never give a
traceback, always exit non-zero with one ``error:`` line, and never touch a user's files.

Every drawn command line holds at least one value that is refused before any work (a study
file that is not one, an unknown grid, a missing dataset, a user's file as ``--out``), so each
example takes milliseconds; the examples are few and bounded.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from study.cli import app
from study.config import available_studies
from vehicle.grids import GRIDS

runner = CliRunner()
FUZZ = settings(max_examples=12, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

#: Words: printable text without control characters or surrogates (an argv cannot hold them).
WORD = st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc")), min_size=0,
               max_size=10)
NUMBER = st.one_of(st.integers(-10, 10).map(str), st.floats(allow_nan=True).map(str), WORD)


@pytest.fixture(scope="module")
def user(tmp_path_factory) -> dict[str, Path]:
    """A user's area: a folder with a note and a data file, a loose file, a garbage TOML."""
    root = tmp_path_factory.mktemp("user")
    mine = root / "mine"
    (mine / "sub").mkdir(parents=True)
    (mine / "notes.txt").write_text("thesis")
    (mine / "sub" / "data.csv").write_text("a,b\n1,2\n")
    (root / "file.txt").write_text("keep")
    (root / "bad.toml").write_text("this is = = not toml [")
    (root / "log.csv").write_text("time,speed\n0,1\n")
    return {"root": root, "mine": mine, "file": root / "file.txt", "bad": root / "bad.toml",
            "log": root / "log.csv", "missing": root / "missing"}


def _snapshot(root: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*")) if ".study" not in p.name}


def _check(user: dict[str, Path], args: list[str]) -> None:
    before = _snapshot(user["root"])
    res = runner.invoke(app, args)
    out = res.output
    assert "Traceback" not in out, (args, out)
    assert res.exception is None or isinstance(res.exception, SystemExit), (args, out)
    assert res.exit_code != 0, (args, out)
    lines = [ln for ln in out.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error: ")]
    assert len(errors) == 1, (args, out)
    assert _snapshot(user["root"]) == before, args


def _out(user, draw_key: str) -> str:
    return str(user[draw_key])


SHIPPED = set(available_studies())


@FUZZ
@given(config=st.sampled_from(["mine", "bad", "missing", "file"]),
       out=st.sampled_from(["mine", "file", "missing"]),
       workers=st.one_of(st.none(), NUMBER), estimators=st.one_of(st.none(), WORD),
       cache=st.sampled_from([None, "file", "missing"]),
       study=st.one_of(st.none(), WORD.filter(lambda w: w not in SHIPPED)))
def test_run(user, config, out, workers, estimators, cache, study):
    args = ["run", "--config", _out(user, config), "--out", _out(user, out), "-q"]
    for opt, value in (("--workers", workers), ("--estimators", estimators),
                       ("--study", study)):
        if value is not None:
            args += [opt, value]
    if cache is not None:
        args += ["--cache", _out(user, cache)]
    _check(user, args)


@FUZZ
@given(grid=WORD.filter(lambda w: w not in GRIDS), out=st.sampled_from(["mine", "file"]),
       vehicle=WORD, sensors=WORD)
def test_simulate(user, grid, out, vehicle, sensors):
    _check(user, ["simulate", "--grid", grid, "--out", _out(user, out), "--vehicle", vehicle,
                  "--sensors", sensors, "-q"])


@FUZZ
@given(log=st.sampled_from(["log", "missing", "file", "mine"]),
       cmap=st.sampled_from(["bad", "missing", "mine"]), out=st.sampled_from(["mine", "file"]),
       min_speed=st.one_of(st.none(), NUMBER), workers=st.one_of(st.none(), NUMBER),
       vehicle=st.one_of(st.none(), WORD))
def test_run_log(user, log, cmap, out, min_speed, workers, vehicle):
    args = ["run-log", "--log", _out(user, log), "--map", _out(user, cmap), "--out",
            _out(user, out), "-q"]
    for opt, value in (("--min-speed-kmh", min_speed), ("--workers", workers),
                       ("--vehicle", vehicle)):
        if value is not None:
            args += [opt, value]
    _check(user, args)


@FUZZ
@given(name=WORD, fmt=st.one_of(st.just("onnx"), WORD), out=st.sampled_from(["file", "mine"]))
def test_export(user, name, fmt, out):
    _check(user, ["export", name or "lstm", "--format", fmt, "--out", _out(user, out)])


@FUZZ
@given(learned=st.one_of(st.none(), WORD), seq_len=st.one_of(st.none(), NUMBER),
       split=st.one_of(st.none(), WORD), data=st.sampled_from(["missing", "mine", "file"]))
def test_train(user, learned, seq_len, split, data, tmp_path_factory):
    pytest.importorskip("torch")
    args = ["train", "--data", _out(user, data), "--out",
            str(tmp_path_factory.mktemp("ck") / "ck"), "-q"]
    for opt, value in (("--learned", learned), ("--seq-len", seq_len), ("--split", split)):
        if value is not None:
            args += [opt, value]
    _check(user, args)
