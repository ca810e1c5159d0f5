#!/usr/bin/env bash
# Forward-kinematics timing of Pybotics 3.1.2 on the nominal iiwa 7 R800, for docs/PERFORMANCE.md.
# Creates scripts/.venv (gitignored) on first use, then runs scripts/pybotics_fk.py in it.
# Usage: bash scripts/pybotics_fk.sh [--repeats N] [--number N] [--seed N]
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv"

if [[ ! -x "$venv/bin/python" ]]; then
    python3 -m venv "$venv"
    # Pybotics 3.1.2 requires numpy<2 and scipy<2; every dependency is pinned so reruns match.
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
        pybotics==3.1.2 numpy==1.26.4 scipy==1.17.1 attrs==26.1.0
fi

exec "$venv/bin/python" "$here/pybotics_fk.py" "$@"
