#!/usr/bin/env bash
# The main job: render a synthetic room, map it, localize its queries (see README).
# The synthetic room comes from the lab: pip install -e ".[lab]" first.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
py=${PYTHON:-}
if [ -z "$py" ]; then
  if [ -x "$here/.venv/bin/python" ]; then py="$here/.venv/bin/python"; else py=python3; fi
fi
if ! "$py" -c "import acesel_lab" 2>/dev/null; then
  echo "demo.sh: error: the demo needs the lab: $py -m pip install -e \"$here[lab]\"" >&2
  exit 2
fi
exec "$py" -m acesel_lab.demo "$@"
