"""Make the README's pictures from the project's own synthetic data (no shared data involved).

    python scripts/readme_figures.py

A therapist's elbow-flexion template and a patient session reaching 55% of its range, analysed
as the nightly job does; writes docs/img/difference.svg and docs/img/poses.svg (the report's own
SVG figures).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import report  # noqa: E402
from pipeline.analysis import analyse_session  # noqa: E402
from pipeline.bvh import read_bvh  # noqa: E402
from pipeline.bvh_write import write_bvh  # noqa: E402
from pipeline.synth import EXERCISES, make_session, make_template  # noqa: E402
from pipeline.templates import load_library  # noqa: E402


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "templates").mkdir()
        for name in ("elbow_flexion", "squat", "shoulder_abduction"):
            write_bvh(make_template(EXERCISES[name], seed=1), tmp / "templates" / f"{name}.bvh")
        s, _ = make_session(EXERCISES["elbow_flexion"], n_reps=3, rom_scale=0.55, idle_start_s=2, seed=4)
        write_bvh(s, tmp / "session.bvh")
        session = read_bvh(tmp / "session.bvh")
        library = load_library(tmp / "templates")
        a = analyse_session(session, library)
        t = a.template
        data = report.session_report_data(
            session,
            t.motion,
            a.alignment,
            session_id=session.session_id,
            template_name=t.name,
            template_start=t.start,
            deviations=a.tables["joint_deviations"].to_pandas(),
            scores=a.recognition.scores,
            recognised=a.exercise,
            recognition=a.recognition,
            feedback=a.tables["feedback"].to_pandas(),
        )
        out = ROOT / "docs" / "img"
        out.mkdir(parents=True, exist_ok=True)
        for name, build in (("difference", report.figure_difference), ("poses", report.figure_poses)):
            (out / f"{name}.svg").write_text(build(data) + "\n")
        print(f"wrote {out / 'difference.svg'} and {out / 'poses.svg'}")


if __name__ == "__main__":
    main()
