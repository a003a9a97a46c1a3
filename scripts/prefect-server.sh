#!/usr/bin/env bash
# Run a real Prefect server for `vtrainer serve` (schedules and run history live in it).
#
#   scripts/prefect-server.sh                 # 127.0.0.1:4200, database under $PREFECT_HOME
#   PREFECT_SERVER_API_HOST=0.0.0.0 scripts/prefect-server.sh   # reachable by other machines
#
# Then, in another terminal:
#   export PREFECT_API_URL=http://127.0.0.1:4200/api
#   vtrainer serve --cron "0 2 * * *"
#
# Dask workers on other machines (vtrainer nightly --dask-address ...) report their task runs
# to this server too: give them the same PREFECT_API_URL (with a host name they can reach).
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PREFECT="${PREFECT:-$HERE/.venv/bin/prefect}"
command -v "$PREFECT" >/dev/null 2>&1 || PREFECT=prefect
export PREFECT_HOME="${PREFECT_HOME:-$HOME/.prefect}"
export PREFECT_SERVER_ANALYTICS_ENABLED="${PREFECT_SERVER_ANALYTICS_ENABLED:-false}"
HOST="${PREFECT_SERVER_API_HOST:-127.0.0.1}"
PORT="${PREFECT_SERVER_API_PORT:-4200}"
echo "Prefect server on http://$HOST:$PORT (UI), API http://$HOST:$PORT/api, database in $PREFECT_HOME"
echo "In the shell that runs vtrainer serve:  export PREFECT_API_URL=http://$HOST:$PORT/api"
exec "$PREFECT" server start --host "$HOST" --port "$PORT" "$@"
