"""analyse_session: recognition, alignment, deviations and feedback as the lake's result tables."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from pipeline.analysis import analyse_session
from pipeline.bvh import read_bvh
from pipeline.bvh_write import write_bvh
from pipeline.config import AnalysisConfig
from pipeline.errors import ParameterError
from pipeline.lake import results_complete, write_results
from pipeline.synth import EXERCISES, EXTRA_ACTIONS, make_session, make_template
from pipeline.templates import load_library
from pipeline.versions import code_version
from schemas import lake as schema
from tests.unit.reference import deviation_summary_ref


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("templates")
    for name in ("elbow_flexion", "squat"):
        write_bvh(make_template(EXERCISES[name], seed=1), root / f"{name}.bvh")
    (root / "elbow_flexion.toml").write_text('key_joints = ["LeftForeArm"]\n')
    return load_library(root)


def _session(tmp_path, spec, **kw):
    m, truth = make_session(spec, **kw)
    p = tmp_path / "s.bvh"
    write_bvh(m, p)
    return read_bvh(p), truth


def test_tables_conform_and_report_the_range_deficit(library, tmp_path):
    s, truth = _session(tmp_path, EXERCISES["elbow_flexion"], n_reps=3, rom_scale=0.55, seed=11)
    a = analyse_session(s, library)
    assert a.exercise == "elbow_flexion"
    for name, sch in schema.RESULT_DATASETS.items():
        t = a.tables[name]
        assert t.schema.equals(sch, check_metadata=False), name
        assert set(t.column("session_id").to_pylist()) <= {s.session_id}
    fp = a.tables["frame_paths"].to_pandas()
    assert len(fp) == s.n_frames and fp.frame.tolist() == list(range(s.n_frames))
    tf = fp.template_frame.to_numpy()
    t = library["elbow_flexion"]
    assert tf.min() >= t.start and tf.max() < t.stop  # original template frames
    rom = a.tables["range_of_motion"].to_pandas()
    elbow = rom[rom.joint == "LeftForeArm"]
    assert len(elbow) >= 1 and (elbow.deficit_deg > 30).all()  # the patient reaches ~55% of 115 degrees
    fb = a.tables["feedback"].to_pandas()
    rng = fb[(fb.kind == "range") & (fb.joint == "left elbow")]
    assert len(rng) >= 1 and rng.text.str.startswith("Bend your left elbow").all()
    dev = a.tables["joint_deviations"].to_pandas()
    assert set(dev.joint) >= {"LeftForeArm"} and len(dev) == s.n_frames * dev.joint.nunique()
    # what the warehouse's progress views read instead of every frame: the stored rows summed up
    summary = a.tables["joint_deviation_summary"].to_pandas()
    pd.testing.assert_frame_equal(summary, deviation_summary_ref(dev)[summary.columns], check_dtype=False, rtol=1e-9)
    rec = a.tables["recognitions"].to_pylist()[0]
    conf = fp.confidence[np.isfinite(fp.confidence)]
    assert rec["path_mean_confidence"] == pytest.approx(conf.mean(), rel=1e-12)
    assert rec["path_unsure_share"] == pytest.approx(fp.unsure.mean(), rel=1e-12) and 0 <= rec["path_unsure_share"] < 1


def test_unrecognised_session_keeps_one_row_per_frame(library, tmp_path):
    s, _ = _session(tmp_path, EXTRA_ACTIONS["neck_rotation"], n_reps=2, seed=5)
    a = analyse_session(s, library)
    assert a.exercise is None and a.alignment is None
    fp = a.tables["frame_paths"].to_pandas()
    assert len(fp) == s.n_frames and fp.exercise.isna().all() and fp.unsure.all()
    rec = a.tables["recognitions"].to_pylist()[0]
    assert rec["exercise"] is None and rec["best_candidate"] in library.names and rec["reason"] != "accepted"
    assert a.tables["feedback"].num_rows == 0 and a.tables["joint_deviations"].num_rows == 0
    assert a.tables["joint_deviation_summary"].num_rows == 0 and rec["path_unsure_share"] == 1.0


def test_write_results_atomic_and_complete(library, tmp_path):
    s, _ = _session(tmp_path, EXERCISES["squat"], n_reps=2, seed=2)
    a = analyse_session(s, library)
    lake = tmp_path / "lake"
    assert not results_complete(lake, a.analysis_version, s.session_id)
    paths = write_results(a, lake)
    assert paths[-1].parent.parent.name == "recognitions"  # written last: the completion marker
    assert results_complete(lake, a.analysis_version, s.session_id)
    back = pq.read_table(paths[0])
    assert back.num_rows == a.tables[paths[0].parent.parent.name].num_rows
    assert not any(".tmp-" in p.name for p in lake.rglob("*"))


def test_paper_model_results_are_stored_apart(library, tmp_path):
    s, _ = _session(tmp_path, EXERCISES["squat"], n_reps=2, seed=2)
    paper = analyse_session(s, library, model="paper")
    default = analyse_session(s, library)
    # library content hash, then the config digest: the two models never share a version
    assert paper.analysis_version == f"{library.version}-{AnalysisConfig.paper().digest()}-{code_version()}"
    assert default.analysis_version.split("-")[1] == AnalysisConfig().digest() != AnalysisConfig.paper().digest()
    assert paper.tables["recognitions"].to_pylist()[0]["model"] == "paper"
    with pytest.raises(ParameterError, match="model='fancy'"):
        analyse_session(s, library, model="fancy")


def test_matrices_kept_only_on_request(library, tmp_path):
    s, _ = _session(tmp_path, EXERCISES["squat"], n_reps=2, seed=2)
    lean = analyse_session(s, library)
    assert lean.alignment.D is None and lean.recognition.D is None
    full = analyse_session(s, library, keep_matrices=True)
    assert full.alignment.D is not None and full.recognition.posterior is not None
    np.testing.assert_array_equal(full.alignment.viterbi_path, lean.alignment.viterbi_path)


def test_the_analysis_keeps_pictures_of_its_matrices_for_the_report(library, tmp_path):
    """session_views: the library posterior over the whole session and the aligned segment's D
    and posterior, as grey PNGs whose extents span what they picture (issue 24)."""
    from pipeline.images import read_gray_png

    s, _ = _session(tmp_path, EXERCISES["elbow_flexion"], n_reps=3, seed=12)
    a = analyse_session(s, library, keep_matrices=True)
    v = a.tables["session_views"].to_pandas().set_index("view")
    assert sorted(v.index) == ["difference", "library", "posterior"]
    for kind, row in v.iterrows():
        px = read_gray_png(row.png)
        assert px.shape == (row.n_rows, row.n_cols) and px.max() > px.min(), kind
    lib = v.loc["library"]
    assert pd.isna(lib.segment) and lib.frame_start == 0 and abs(lib.n_cols * lib.col_frames - s.n_frames) < lib.col_frames
    assert list(lib.labels) == list(library.names) and len(lib.path) == lib.n_cols
    d = v.loc["difference"]
    t = a.template
    assert d.segment == 0 and d.row_start == t.start
    assert abs(d.n_rows * d.row_frames - (t.stop - t.start)) <= d.row_frames  # the template's active span
    # the picture is D itself where no pooling was needed: its darkest cell is where D is least
    D = a.alignment.D
    levels = read_gray_png(d.png).astype(float)
    if d.row_frames == 1 and d.col_frames == 1:
        np.testing.assert_allclose(levels / 255 * d.value_max, np.minimum(D, d.value_max), atol=d.value_max / 255)
