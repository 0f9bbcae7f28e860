#!/usr/bin/env bash
# Install forklift-station and start the server with the simulated forklift on the default map.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install -q -c constraints.txt -e .
exec forklift serve "$@"
