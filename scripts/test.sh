#!/usr/bin/env bash
# Fresh-machine test set-up and run: installs every package and server the tests use, then runs
# ruff, mypy and pytest. This is the README's second command and what .ci/run calls.
set -euo pipefail
cd "$(dirname "$0")/.."

# Debian's mosquitto for the MQTT tests (the tests start their own broker; the service is not used).
if ! command -v mosquitto >/dev/null 2>&1 && [ ! -x /usr/sbin/mosquitto ]; then
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  $sudo_cmd apt-get install -y -qq --no-install-recommends mosquitto >/dev/null
fi
# Debian's chromium for the operator page's browser tests (Playwright drives it by executable_path;
# Playwright's own browser download is never used).
if [ ! -x /usr/bin/chromium ]; then
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  $sudo_cmd apt-get install -y -qq chromium >/dev/null
fi

python3 -m venv .venv
.venv/bin/pip install -q -e '.[test]'
# MAVProxy without its GUI stack (vtk, opencv: 1.5 GB); its headless deps come from the [test] extra.
.venv/bin/pip install -q --no-deps MAVProxy

.venv/bin/ruff check .
.venv/bin/mypy
# one worker per core (-n auto), each test file on one worker (its module fixtures set up once)
.venv/bin/pytest -q -n auto --dist loadfile --durations=25 "$@"
