"""``vtrainer serve [--cron "0 2 * * *"]``: run the nightly flow on a schedule.

Serving needs a real Prefect server (schedules live in its database): start one with
``scripts/prefect-server.sh`` and point ``PREFECT_API_URL`` at it. The served flow takes the
same options as ``vtrainer nightly``; each scheduled run uses them as its parameters.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["add_parser", "run", "DEFAULT_CRON", "NO_SERVER"]

DEFAULT_CRON = "0 2 * * *"

NO_SERVER = """\
error: vtrainer serve needs a Prefect server, and PREFECT_API_URL is not set.

Start one beside it (it keeps the schedule and the run history), then serve:

    scripts/prefect-server.sh                       # terminal 1: server on 127.0.0.1:4200
    export PREFECT_API_URL=http://127.0.0.1:4200/api
    vtrainer serve --cron "0 2 * * *"               # terminal 2

To run the job once now without any server, use: vtrainer nightly
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    from flows.commands.nightly import add_common_options

    p = sub.add_parser(
        "serve",
        help="serve the nightly job on a cron schedule (needs a Prefect server)",
        description=(
            "Register the nightly flow with the Prefect server at $PREFECT_API_URL under the "
            "deployment name 'vtrainer-nightly' and run it on a cron schedule until stopped "
            "(Ctrl-C). Start a server first with scripts/prefect-server.sh."
        ),
    )
    p.add_argument("--cron", default=DEFAULT_CRON, help=f"cron schedule, server time zone (default {DEFAULT_CRON!r})")
    p.add_argument("--name", default="vtrainer-nightly", help="deployment name (default vtrainer-nightly)")
    add_common_options(p)
    p.set_defaults(func=run)


def api_url() -> str | None:
    """The configured Prefect API URL (environment or active profile), or None."""
    from prefect.settings import PREFECT_API_URL

    return PREFECT_API_URL.value() or None


def run(args: argparse.Namespace) -> int:
    from flows.commands.nightly import flow_parameters, quiet_prefect

    params = flow_parameters(args)
    quiet_prefect(warehouse=params["warehouse"])
    url = api_url()
    if not url:
        sys.stderr.write(NO_SERVER)
        return 2
    from flows.runtime import check_prefect_api

    problem = check_prefect_api(url)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    try:
        from prefect.client.schemas.schedules import construct_schedule

        construct_schedule(cron=args.cron)
    except Exception as exc:
        print(f"error: --cron {args.cron!r} is not a valid cron expression: {exc}", file=sys.stderr)
        return 2
    from flows.night import nightly_flow

    print(f"serving nightly flow as {args.name!r} on {args.cron!r} via {url} (Ctrl-C to stop)", flush=True)
    nightly_flow.serve(name=args.name, cron=args.cron, parameters=params)
    return 0
