#!/usr/bin/env bash
# The README's test command: set up (idempotent) and run the whole pytest suite, slow tests included.
# Extra arguments go to pytest (e.g. scripts/run_tests.sh tests/core -k gated).
set -euo pipefail
# shellcheck source=scripts/prepare.sh
source "$(dirname "${BASH_SOURCE[0]}")/prepare.sh"
args=(-q --durations=15)
if [ "${CI:-}" = "true" ]; then
  export TQDM_DISABLE=1         # no progress bars in CI logs
  args+=(-p no:cacheprovider)
fi
exec python -m pytest "${args[@]}" "$@"
