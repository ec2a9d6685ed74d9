#!/usr/bin/env bash
# The main job: render a synthetic room, map it, localize its queries (see README).
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
py=${PYTHON:-}
if [ -z "$py" ]; then
  if [ -x "$here/.venv/bin/python" ]; then py="$here/.venv/bin/python"; else py=python3; fi
fi
exec "$py" -m acesel_ros.cli.demo "$@"
