#!/usr/bin/env bash
# Fresh machine to a first comparison report: set up, then demonstrations, small policies, comparison.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m harness.quickstart "$@"
