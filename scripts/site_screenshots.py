"""Screenshots of the clinic site for the README, taken in headless Chromium.

    python scripts/site_screenshots.py                   # a fresh demo clinic, pages only
    python scripts/site_screenshots.py --site data/site  # an existing site (after `make run`)

Writes docs/img/site-index.png (the index) and docs/img/site-patient.png (a patient page) at a
tablet's width (1024 CSS pixels). Without ``--site`` it makes a demo clinic in a temporary
folder, runs the night over it without the site step and renders the index and patient pages
from the warehouse (the session reports the pages link are not drawn: the pictures do not
show them). Needs playwright (``pip install -e '.[dev]'``) and Debian's Chromium
(``apt-get install chromium``, or ``VTRAINER_CHROMIUM=/path/to/chrome``).

:func:`chromium_path` and :func:`launch_chromium` are how the browser tests start Chromium too.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: Chromium as it runs here: headless, as root (no sandbox), never reaching the network itself
CHROMIUM_ARGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic")  # fmt: skip
#: a tablet held landscape
TABLET = {"width": 1024, "height": 768}


def chromium_path() -> str | None:
    """``$VTRAINER_CHROMIUM``, else the first of chromium, chromium-browser, google-chrome on PATH."""
    explicit = os.environ.get("VTRAINER_CHROMIUM")
    if explicit:
        return explicit if Path(explicit).is_file() else None
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def launch_chromium(playwright, executable: str):
    """The system's Chromium under playwright (a fresh temporary profile: playwright's default)."""
    return playwright.chromium.launch(executable_path=executable, args=list(CHROMIUM_ARGS), headless=True)


def _demo_site(tmp: Path, patients: int, weeks: int) -> Path:
    from flows.commands.nightly import quiet_prefect
    from flows.demo_clinic import make_demo_clinic
    from flows.night import run_nightly
    from flows.site import clinic_data
    from pipeline.site import site_pages, write_pages

    quiet_prefect()
    make_demo_clinic(tmp, n_patients=patients, n_weeks=weeks, seed=0)
    run_nightly(tmp / "inbox", tmp / "templates", tmp / "lake", tmp / "clinic.duckdb", workers=2)
    data, _ = clinic_data(tmp / "clinic.duckdb")
    write_pages(site_pages(data), tmp / "site")
    return tmp / "site"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--site", type=Path, default=None, help="an existing site folder (default: build a demo)")
    ap.add_argument("--patient", default=None, help="the patient page to show (default: the index's first)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img", help="where the PNGs go")
    ap.add_argument("--patients", type=int, default=4, help="patients of the demo clinic (default 4)")
    ap.add_argument("--weeks", type=int, default=6, help="weeks of the demo clinic (default 6)")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    exe = chromium_path()
    if exe is None:
        print("error: no Chromium found (apt-get install chromium, or set VTRAINER_CHROMIUM)", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        site = args.site or _demo_site(Path(tmp), args.patients, args.weeks)
        if not (site / "index.html").is_file():
            print(f"error: {site}/index.html does not exist (run `vtrainer site` first)", file=sys.stderr)
            return 1
        args.out.mkdir(parents=True, exist_ok=True)
        with sync_playwright() as p:
            browser = launch_chromium(p, exe)
            page = browser.new_page(viewport=TABLET)
            page.goto((site / "index.html").resolve().as_uri())
            page.screenshot(path=str(args.out / "site-index.png"), full_page=True)
            pid = args.patient or page.locator("#patients tbody tr").first.get_attribute("data-patient")
            page.goto((site / "patients" / f"{pid}.html").resolve().as_uri())
            height = min(page.evaluate("document.documentElement.scrollHeight"), 1500)
            page.set_viewport_size({"width": TABLET["width"], "height": height})
            page.screenshot(path=str(args.out / "site-patient.png"))
            browser.close()
    for name in ("site-index.png", "site-patient.png"):
        print(args.out / name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
