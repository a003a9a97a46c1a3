"""``vtrainer config``: the analysis settings in effect, their digest and the analysis version.

``vtrainer config [--paper] [--config FILE.toml] [--templates DIR]`` prints the whole
:class:`~pipeline.config.AnalysisConfig` as TOML (a file ``--config`` and the nightly job read
back), then comment lines with the config digest, the code version and, with a template
folder, the library version and the analysis version every result of tonight's night would
carry. Copy the output to a file, change a setting, pass it with ``vtrainer nightly --config``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "config",
        help="print the analysis settings in effect (TOML), their digest and the analysis version",
        description=(
            "Print every setting that changes an analysis result, as a TOML file that `vtrainer "
            "nightly --config` reads. A stored result is redone exactly when the template library, "
            "these settings or the analysis code differ from the ones that made it."
        ),
    )
    p.add_argument("--paper", action="store_true", help="start from the paper's model")
    p.add_argument("--config", type=Path, default=None, metavar="FILE.toml", help="overrides to apply (default: $VTRAINER_ANALYSIS_CONFIG)")
    p.add_argument("--templates", type=Path, default=None, metavar="DIR", help="also print the library and analysis versions of this template folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from flows.settings import get_settings
    from pipeline.config import load_config
    from pipeline.versions import analysis_version, code_version

    path = args.config or get_settings().analysis_config
    cfg = load_config(path, model="paper" if args.paper else "default")
    print(cfg.to_toml(), end="")
    print(f"\n# config digest    {cfg.digest()}")
    print(f"# code version     {code_version()}")
    if args.templates is not None:
        from pipeline.templates import load_library

        lib = load_library(args.templates, config=cfg.templates)
        print(f"# library version  {lib.version} ({len(lib)} templates in {lib.path})")
        print(f"# analysis version {analysis_version(lib.version, cfg)}")
    return 0
