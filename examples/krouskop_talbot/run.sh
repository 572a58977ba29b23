#!/usr/bin/env bash
# Reproduce Krouskop & Talbot (all three studies) and write report/index.html.
#
#   examples/krouskop_talbot/run.sh            # the paper's protocol, 2 seeds per point
#   examples/krouskop_talbot/run.sh --quick    # 300 + 1500 collisions per particle, 1 seed (CI)
#   examples/krouskop_talbot/run.sh --scheduler tcp://host:8786   # on an existing dask cluster
#
# Finished runs are cached (default ~/.cache/granular, or --cache DIR): run it
# again, or after an interruption, and only the missing state points are simulated.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
cd "$root"
if ! python -c "import granular_ext._loop" 2>/dev/null; then
    python setup.py build_ext --inplace
fi
export PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}"
exec python -m granular.cli reproduce -o "${REPORT_DIR:-report}" "$@"
