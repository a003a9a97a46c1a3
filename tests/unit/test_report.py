"""Reports: every figure present in the page and not blank, for a synthetic and a real session."""

from __future__ import annotations

import base64
import datetime as dt
import io
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from pipeline import report as R
from pipeline.align import AlignConfig, align
from pipeline.bvh import read_bvh

SHARED_BVH = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bvh"
TAKES = SHARED_BVH / "animated-drawings-27j"
NO_SHARED = f"real BVH set not found at {TAKES} (../shared is not part of a fresh clone)"

_IMG = re.compile(r'<img alt="([^"]+)" data-figure="([^"]+)" src="data:image/png;base64,([A-Za-z0-9+/=]+)">')
_SVG_FIG = re.compile(r'<figure data-figure="([^"]+)" id="fig-[^"]+" aria-label="([^"]+)">\n(<svg .*?</svg>)\n<figcaption>', re.S)
_SVG_NS = "{http://www.w3.org/2000/svg}"
_MATRICES = {"difference", "posterior", "library", "deviation"}  # figures drawn around a picture


def figures_in(page: str) -> dict[str, np.ndarray]:
    """``{data-figure id: RGBA pixels}`` of every embedded PNG ``<img>`` in ``page`` (progress figures)."""
    out = {}
    for alt, fid, b64 in _IMG.findall(page):
        assert alt.strip(), f"figure {fid} has an empty alt text"
        out[fid] = mpimg.imread(io.BytesIO(base64.b64decode(b64)), format="png")
    return out


def svg_figures_in(page: str) -> dict[str, ET.Element]:
    """``{data-figure id: parsed <svg>}`` of every inline SVG figure in ``page`` (session figures)."""
    out = {}
    for fid, label, svg in _SVG_FIG.findall(page):
        assert label.strip(), f"figure {fid} has an empty label"
        out[fid] = ET.fromstring(svg)  # well-formed XML, or this raises
    return out


def svg_pictures(svg: ET.Element) -> list[np.ndarray]:
    """The RGBA pixels of every ``data:`` PNG ``<image>`` in an SVG."""
    out = []
    for im in svg.iter(f"{_SVG_NS}image"):
        href = im.get("href")
        assert href.startswith("data:image/png;base64,"), href[:40]
        out.append(mpimg.imread(io.BytesIO(base64.b64decode(href.split(",", 1)[1])), format="png"))
    return out


def _check_png(fid: str, px: np.ndarray, *, min_shape=(150, 300)) -> None:
    px = px[..., :3]
    assert px.shape[0] >= min_shape[0] and px.shape[1] >= min_shape[1], (fid, px.shape)
    colours = np.unique((px.reshape(-1, 3) * 255).astype(np.uint8), axis=0)
    assert len(colours) > 20, f"figure {fid} has only {len(colours)} colours"
    assert px.var() > 1e-3, f"figure {fid} is nearly blank (variance {px.var():.2e})"
    ink = np.mean(px.mean(axis=-1) < 0.9)  # share of pixels clearly not white
    assert ink > 0.01, f"figure {fid} has almost no ink ({ink:.3%})"


def check_figures(page: str, ids) -> dict:
    """Every id is a ``<figure data-figure=...>`` that is not blank: a PNG with ink (progress), or
    an SVG with axes, words and marks, its matrix picture (if any) a PNG with many colours."""
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert "<script" not in page and 'src="http' not in page and 'href="http' not in page.replace('xmlns="http', "")
    pngs, svgs = figures_in(page), svg_figures_in(page)
    for fid in ids:
        assert f'<figure data-figure="{fid}"' in page, f"figure {fid} missing"
        if fid in pngs:
            _check_png(fid, pngs[fid])
            continue
        assert fid in svgs, f"figure {fid} has neither a PNG nor an SVG"
        svg = svgs[fid]
        words = [t.text for t in svg.iter(f"{_SVG_NS}text") if t.text and t.text.strip()]
        assert len(words) >= 3, f"figure {fid} has only {len(words)} words"
        marks = sum(1 for tag in ("polyline", "path", "rect", "circle", "line", "image") for _ in svg.iter(f"{_SVG_NS}{tag}"))
        assert marks >= 6, f"figure {fid} has only {marks} marks"
        if fid in _MATRICES:
            pics = svg_pictures(svg)
            assert pics, f"figure {fid} has no picture of its matrix"
            _check_png(fid, pics[0], min_shape=(2, 50))
    return {**pngs, **svgs}


# ------------------------------------------------------------------ a synthetic skeleton

_HIERARCHY = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Neck
    {
      OFFSET 0 10 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 5 0
      }
    }
    JOINT LeftArm
    {
      OFFSET 4 9 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT LeftForeArm
      {
        OFFSET 7 0 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 6 0 0
        }
      }
    }
    JOINT RightArm
    {
      OFFSET -4 9 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT RightForeArm
      {
        OFFSET -7 0 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET -6 0 0
        }
      }
    }
  }
  JOINT LeftUpLeg
  {
    OFFSET 3 -1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftLeg
    {
      OFFSET 0 -12 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 -12 0
      }
    }
  }
  JOINT RightUpLeg
  {
    OFFSET -3 -1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT RightLeg
    {
      OFFSET 0 -12 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 -12 0
      }
    }
  }
}
"""
_N_JOINTS = 11  # Hips + 10


def _take(phase: np.ndarray, *, amplitude: float, fps: float, rng) -> bytes:
    """A right-arm wave: shoulder raises, elbow bends, a little body sway."""
    n = len(phase)
    vals = np.zeros((n, 6 + 3 * (_N_JOINTS - 1)))
    vals[:, 1] = 25 + 0.2 * np.sin(phase)  # root height
    vals[:, 3] = 3 * np.sin(phase)  # root sway (removed in the stick figures)
    j = {name: 6 + 3 * k for k, name in enumerate(
        ["Spine", "Neck", "LeftArm", "LeftForeArm", "RightArm", "RightForeArm", "LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg"])}
    vals[:, j["RightArm"]] = -amplitude * (1 - np.cos(phase)) / 2  # Z: raise the right arm
    vals[:, j["RightForeArm"]] = -0.8 * amplitude * np.sin(phase) ** 2
    vals[:, j["LeftArm"]] = -70 + 5 * np.sin(phase)
    vals[:, j["Spine"] + 1] = 5 * np.sin(phase / 2)
    vals[:, j["LeftLeg"] + 1] = 10 * np.sin(phase) ** 2
    vals += rng.normal(0, 0.3, vals.shape) * (np.arange(vals.shape[1]) >= 3)
    rows = "\n".join(" ".join(f"{v:.4f}" for v in r) for r in vals)
    return (_HIERARCHY + f"MOTION\nFrames: {n}\nFrame Time: {1 / fps:.6f}\n{rows}\n").encode()


@pytest.fixture(scope="module")
def synthetic():
    rng = np.random.default_rng(7)
    fps = 30.0
    template = read_bvh(_take(np.linspace(0, 4 * np.pi, 120), amplitude=120, fps=fps, rng=rng), label="template.bvh")
    # the patient waves slower, with less range, after a short idle lead-in
    phase = np.concatenate([np.zeros(15), np.linspace(0, 4 * np.pi, 150)])
    session = read_bvh(_take(phase, amplitude=80, fps=fps, rng=rng), label="session.bvh")
    al = align(template, session, AlignConfig(), keep_matrices=True)
    rows = al.D.shape[0]
    lib = np.vstack([al.posterior, np.full((60, al.posterior.shape[1]), 1e-6, dtype=np.float32)])

    class Rec:  # the attributes of pipeline.recognize.Recognition the report reads
        names = ("wave", "squat")
        block_starts = (0, rows)
        posterior = lib
        path = np.searchsorted(al.template_index, al.viterbi_path)
        scores = {"wave": {"score": 0.61, "coverage": 0.9, "path_share": 0.95},
                  "squat": {"score": 0.0, "coverage": 0.1, "path_share": 0.05}}

    feedback = pd.DataFrame({
        "frame_start": [40, 90], "frame_end": [70, 130], "joint": ["right shoulder", "right elbow"],
        "skeleton_joint": ["RightArm", "RightForeArm"], "degrees": [38.0, 25.0],
        "text": ["Raise your right arm by 38 degrees", "Bend your right elbow <more>"], "kind": ["range", "pose"],
    })
    data = R.session_report_data(
        session, template, al, session_id="synthetic01", template_name="wave", recognition=Rec(),
        recognised="wave", feedback=feedback, meta={"patient": "p-test", "recorded on": dt.date(2025, 1, 6)},
    )
    data.meta_for_tests = {"recognition": Rec, "alignment": al, "session": session, "template": template}
    return data


def test_synthetic_session_report(synthetic, tmp_path):
    path = R.write_session_report(synthetic, tmp_path / "s.html")
    page = path.read_text()
    figs = check_figures(page, R.SESSION_FIGURES)
    assert set(figs) == set(R.SESSION_FIGURES) and set(svg_figures_in(page)) == set(R.SESSION_FIGURES)
    assert "&lt;more&gt;" in page and "<more>" not in page  # messages are escaped
    assert 'data-feedback="2"' in page
    # what a therapist acts on comes first: the messages above every figure
    assert page.index('data-feedback="2"') < min(page.index(f'data-figure="{f}"') for f in R.SESSION_FIGURES)
    assert "p-test" in page and "2025-01-06" in page
    assert len(synthetic.poses) == 3
    frames = [m.frame for m in synthetic.poses]
    assert frames == sorted(frames) and min(np.diff(frames)) >= synthetic.n_frames // 10
    for m in synthetic.poses:
        assert m.session_xyz.shape == m.template_xyz.shape and m.session_xyz.shape[1] == 3
        assert 0 <= m.template_frame < synthetic.meta_for_tests["template"].n_frames
        assert m.highlight and m.session_marked.shape[0] >= 1


def test_a_routine_report_shows_its_timeline_segments_and_feedback_per_segment(synthetic):
    import dataclasses
    import re

    segs = pd.DataFrame({
        "segment": [0, 1], "start_frame": [15, 100], "end_frame": [99, 164], "start_s": [0.5, 100 / 30], "end_s": [100 / 30, 165 / 30],
        "exercise": ["wave", None], "n_repetitions": pd.array([2, pd.NA], dtype="Int32"), "coverage": [0.9, 0.2],
        "mean_confidence": [0.01, 0.002], "reason": ["accepted", "no exercise of the library does what this session does"],
    })  # fmt: skip
    fb = synthetic.feedback.assign(segment=[0, 0])
    page = R.render_session_report(dataclasses.replace(synthetic, segments=segs, feedback=fb))
    assert 'data-routine="2"' in page and '<figure data-figure="timeline">' in page
    # the timeline: one box per segment, named with its repetitions (screen readers too)
    assert re.findall(r'<rect class="segment" data-exercise="([^"]*)"', page) == ["wave", ""]
    assert "0.5–3.3 s wave ×2; 3.3–5.5 s no exercise" in page
    assert re.findall(r'<tr data-segment="(\d)"><td class="num">\d</td><td class="num">([^<]+)</td>', page) == [("0", "0.5–3.3"), ("1", "3.3–5.5")]
    # each segment's messages under its own heading: both in the first, none in the second
    assert "<h3>Segment 0: wave, 0.5–3.3 s</h3>" in page and "<h3>Segment 1: no exercise, 3.3–5.5 s</h3>" in page
    assert page.index("Segment 0: wave") < page.index('data-feedback="2"') < page.index("Segment 1: no exercise")
    assert 'data-feedback="none" data-segment="1"' in page
    # a session of one segment reads as before: no routine section
    one = R.render_session_report(dataclasses.replace(synthetic, segments=segs.iloc[:1], feedback=fb))
    assert "data-routine" not in one and 'data-feedback="2"' in one


def test_deviation_matrix_places_rows():
    df = pd.DataFrame({"frame": [0, 0, 2], "joint": ["A", "B", "A"], "anatomical": ["left knee", None, "left knee"],
                       "angle_deg": [1.0, 2.0, 3.0]})
    m, labels = R.deviation_matrix(df, 4)
    assert labels == ["left knee (A)", "B"]
    np.testing.assert_array_equal(m[0], [1.0, np.nan, 3.0, np.nan])
    np.testing.assert_array_equal(m[1], [2.0, np.nan, np.nan, np.nan])


def test_pose_moments_rejects_mismatched_frames(synthetic):
    from pipeline.errors import ParameterError

    with pytest.raises(ParameterError, match="deviation has 3 frames"):
        R.pose_moments(None, None, np.zeros(5, dtype=int), np.zeros((2, 3)), ["a", "b"])


def test_unrecognised_session_report(synthetic):
    known = synthetic.meta_for_tests["recognition"]

    class Rec:
        names = ("wave",)
        block_starts = (0,)
        posterior = known.posterior[: known.block_starts[1]]
        path = known.path
        confidence = synthetic.confidence
        scores = {"wave": {"score": 0.01, "coverage": 0.2}}

    class Session:
        n_frames = synthetic.n_frames
        fps = synthetic.fps

    data = R.session_report_data(Session(), None, None, session_id="none01", template_name=None, recognition=Rec())
    page = R.render_session_report(data)
    figs = svg_figures_in(page)
    assert set(figs) == set(R.SESSION_FIGURES)  # placeholders say why instead of drawing
    assert "no exercise recognised, so the session was not aligned" in page
    check_figures(page, ["scores", "library", "confidence"])
    assert "No corrective messages" in page


def test_progress_report(tmp_path):
    days = pd.to_datetime(["2025-01-06", "2025-01-13", "2025-01-20"]).date
    sessions = pd.DataFrame({
        "patient_id": "p1", "exercise": ["squat"] * 3 + [None], "recorded_on": list(days) + [days[-1]],
        "session_id": ["a", "b", "c", "d"], "coverage": [0.6, 0.8, 0.95, np.nan],
        "mean_confidence": [0.05, 0.2, 0.4, np.nan], "unsure_share": [0.3, 0.1, 0.05, np.nan],
        "mean_deviation_deg": [18.0, 12.0, 8.0, np.nan], "mean_session_peak_deg": [60.0, 75.0, 88.0, np.nan],
        "mean_template_peak_deg": [95.0] * 3 + [np.nan], "n_feedback": [5, 3, 1, 0],
    })
    rom = pd.DataFrame({
        "session_id": list("aabbcc"), "recorded_on": np.repeat(days, 2), "exercise": "squat",
        "joint": ["LeftLeg", "RightLeg"] * 3, "anatomical": ["left knee", "right knee"] * 3,
        "session_peak_deg": [55, 65, 70, 80, 85, 91], "template_peak_deg": [95.0, 96.0] * 3,
    })
    path = R.write_progress_report(R.ProgressReportData("p1", sessions, rom), tmp_path / "p.html")
    page = path.read_text()
    check_figures(page, ["progress-squat"])
    assert page.count("<tr>") >= 5  # header + 4 sessions in the table


def test_real_session_report(tmp_path):
    if not (TAKES / "wave_hello_2.bvh").is_file():
        pytest.skip(NO_SHARED)
    template = read_bvh(TAKES / "wave_hello_1.bvh")
    session = read_bvh(TAKES / "wave_hello_2.bvh")
    al = align(template, session, keep_matrices=True)
    data = R.session_report_data(session, template, al, session_id="wave_hello_2", template_name="wave_hello",
                                 scores={"wave_hello": {"score": 0.5, "coverage": 0.9}}, recognised="wave_hello")
    page = R.write_session_report(data, tmp_path / "real.html").read_text()
    check_figures(page, [f for f in R.SESSION_FIGURES if f != "library"])
    assert "right shoulder" in page or data.deviation_joints  # anatomical labels reached the data
    assert len(data.poses) == 3


def test_range_moment_shows_the_two_peaks_the_feedback_compares(tmp_path):
    """A 55% elbow range deficit: the first pose row is the patient's peak beside the template's."""
    from pipeline.analysis import analyse_session
    from pipeline.bvh import read_bvh as _read
    from pipeline.bvh_write import write_bvh as _write
    from pipeline.report import range_moments
    from pipeline.synth import EXERCISES, make_session, make_template
    from pipeline.templates import load_library

    (tmp_path / "t").mkdir()
    _write(make_template(EXERCISES["elbow_flexion"], seed=1), tmp_path / "t" / "elbow_flexion.bvh")
    s, _ = make_session(EXERCISES["elbow_flexion"], n_reps=3, rom_scale=0.55, seed=4)
    _write(s, tmp_path / "s.bvh")
    s = _read(tmp_path / "s.bvh")
    a = analyse_session(s, load_library(tmp_path / "t"))
    moments = range_moments(s, a.template.motion, a.tables["feedback"].to_pandas())
    assert len(moments) == 1
    m = moments[0]
    assert m.highlight == ("left elbow",) and "flexion peak" in m.label
    assert m.deviation_deg > 30  # template peak ~120 degrees, patient ~70


def test_reports_are_private_files(tmp_path):
    """Reports hold patient data: owner and group only, whatever the umask, folders included."""
    import os
    import stat

    from pipeline.report.html import _write

    old = os.umask(0o022)
    try:
        p = _write("<html></html>", tmp_path / "a" / "b" / "r.html")
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o660
    assert stat.S_IMODE((tmp_path / "a").stat().st_mode) == 0o770
    assert stat.S_IMODE((tmp_path / "a" / "b").stat().st_mode) == 0o770


# ------------------------------------------------------------------ issue 12: names from files are plain text


@pytest.mark.parametrize("name", ["knee $x^$ bend", "$\\alpha_$", "cost $5 or $6"])
def test_a_template_name_with_dollars_does_not_stop_the_report(synthetic, name):
    """A template name containing $...$ stopped every report (matplotlib parsed it as mathtext)."""
    import dataclasses

    page = R.render_session_report(dataclasses.replace(synthetic, template_name=name))
    check_figures(page, ["difference", "scores"])


def test_an_exercise_name_with_dollars_does_not_stop_the_progress_report():
    days = pd.to_datetime(["2025-01-06", "2025-01-13"]).date
    sessions = pd.DataFrame({
        "patient_id": "p1", "exercise": ["$x^$ squat"] * 2, "recorded_on": list(days), "session_id": ["a", "b"],
        "coverage": [0.6, 0.8], "mean_confidence": [0.05, 0.2], "unsure_share": [0.3, 0.1],
        "mean_deviation_deg": [18.0, 12.0], "mean_session_range_deg": [60.0, 75.0],
        "mean_template_range_deg": [95.0, 95.0], "n_feedback": [5, 3],
    })
    page = R.render_progress_report(R.ProgressReportData("p1", sessions, None))
    assert "progress-" in page and "$x^$ squat" in page
