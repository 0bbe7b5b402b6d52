"""Every learned checkpoint kind carries an integrity hash over the fields that determine its
output: an edited normalization or target scale is refused, not run (issue 21: portable ran
0.18 -> 4.2 m/s RMSE after such an edit)."""

from __future__ import annotations

import json
import shutil

import pytest

from estimators.learned import checkpoint as ck


def _copy(name: str, tmp_path):
    w, m = ck.paths(name)
    shutil.copy(w, tmp_path / w.name)
    shutil.copy(m, tmp_path / m.name)
    return tmp_path / m.name


@pytest.mark.parametrize("name", ck.SHIPPED)
def test_every_shipped_checkpoint_is_sealed(name):
    meta = ck.load(name).metadata
    assert meta["format_version"] == ck.FORMAT_VERSION == 2
    assert meta["integrity_sha256"] == ck.integrity_digest(meta)


@pytest.mark.parametrize("edit", [
    lambda m: m["normalization"]["ay"].__setitem__("mean", m["normalization"]["ay"]["mean"] + 0.5),
    lambda m: m.__setitem__("target_scale_m_s", m["target_scale_m_s"] * 2.0),
    lambda m: m["features"]["taps"].__setitem__(0, 81),
])
def test_an_edited_output_field_is_refused(tmp_path, edit):
    path = _copy("portable", tmp_path)
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta, indent=1))
    with pytest.raises(ck.LearnedCheckpointError, match="integrity SHA-256 .* was edited"):
        ck.load(path)


def test_provenance_may_change_and_a_version_1_file_is_upgraded_only_on_request(tmp_path):
    path = _copy("ffn", tmp_path)
    meta = json.loads(path.read_text())
    meta["seed"] = 123  # provenance: not an output field
    path.write_text(json.dumps(meta, indent=1))
    ck.load(path)
    meta["format_version"] = 1
    del meta["integrity_sha256"]
    path.write_text(json.dumps(meta, indent=1))
    with pytest.raises(ck.LearnedCheckpointError, match="format version 1 has no integrity"):
        ck.load(path)
    ck.upgrade(path)
    assert ck.load(path).metadata["integrity_sha256"] == ck.integrity_digest(meta | {
        "format_version": 2})
