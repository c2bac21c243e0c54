#!/usr/bin/env bash
# CI: the SocketCAN suite (tests/socketcan, marker "socketcan") on real kernel
# SocketCAN, inside a throwaway VM booted by tools/vcan-vm.
#
# usage: tools/ci_socketcan.sh [VENV]     (default .venv; the venv needs pytest)
#
# Fails when a test fails or errors, when the VM could not run the suite, and when
# no test passed -- a suite skipped entirely inside the VM means the VM has no
# SocketCAN. Inside the VM EXO_HIL_REQUIRE_SOCKETCAN=1 also turns the suite's
# "no SocketCAN" skip into a failure. Prints the boot and suite times.
#
# Python in the VM is 15-80x slower than here (every file lookup is a 9p round
# trip). Scanning every installed distribution for pytest plugins costs ~15 s
# there, so plugin autoloading is off and only pytest-timeout is loaded (the
# project's ini sets a timeout); hypothesis' plugin alone would take ~10 s, and a
# test using @given still runs without it. No cache provider: it would write
# .pytest_cache into the checkout.
#
# The suite takes 390 s in a quiet hour and took 493 s in a slow one (2026-12-21), so
# the VM gets 1200 s (CI_SOCKETCAN_TIMEOUT_S) before it is killed.
set -euo pipefail
cd "$(dirname "$0")/.."

fail() {
    printf 'ci_socketcan: FAIL: %s\n' "$*" >&2
    exit 1
}

venv=$(cd "${1:-.venv}" 2>/dev/null && pwd) || fail "no virtual environment ${1:-.venv}"
python=$venv/bin/python
[[ -x $python ]] || fail "no $python"

work=$(mktemp -d "${TMPDIR:-/tmp}/ci-socketcan.XXXXXX")
trap 'rm -rf "$work"' EXIT

t0=${EPOCHREALTIME/./}
status=0
tools/vcan-vm --timeout "${CI_SOCKETCAN_TIMEOUT_S:-1200}" --timings "$work/timings" \
    -e EXO_HIL_REQUIRE_SOCKETCAN=1 -e PYTEST_DISABLE_PLUGIN_AUTOLOAD=1 \
    -e VIRTUAL_ENV="$venv" -e PATH="$venv/bin:$PATH" -- \
    "$python" -m pytest -m socketcan tests/socketcan -q -p pytest_timeout \
    -p no:cacheprovider --junitxml="$work/junit.xml" || status=$?
total_us=$((${EPOCHREALTIME/./} - t0))

case "$status" in
    124) fail "the VM run timed out" ;;
    125) fail "tools/vcan-vm could not run the suite (see its messages above)" ;;
esac
[[ -s $work/junit.xml ]] || fail "pytest wrote no report (exit status $status)"

# passed failed errors skipped, summed over the report's test suites.
read -r passed failed errors skipped < <("$python" - "$work/junit.xml" <<'EOF'
import sys
import xml.etree.ElementTree as ET

root = ET.parse(sys.argv[1]).getroot()
suites = [root] if root.tag == "testsuite" else root.findall("testsuite")
n = {k: sum(int(s.get(k, 0)) for s in suites) for k in ("tests", "failures", "errors", "skipped")}
passed = n["tests"] - n["failures"] - n["errors"] - n["skipped"]
print(passed, n["failures"], n["errors"], n["skipped"])
EOF
)

boot_s='?' suite_s='?'
if [[ -f $work/timings ]]; then
    boot_s=$(sed -n 's/^boot_s=//p' "$work/timings")
    suite_s=$(sed -n 's/^command_s=//p' "$work/timings")
fi
printf 'ci_socketcan: %s passed, %s failed, %s errors, %s skipped; ' \
    "$passed" "$failed" "$errors" "$skipped"
printf 'VM boot %s s, suite %s s, total %d.%d s\n' "$boot_s" "$suite_s" \
    "$((total_us / 1000000))" "$(((total_us % 1000000) / 100000))"

((failed == 0 && errors == 0)) || fail "$failed failed, $errors errors"
((passed > 0)) || fail "no socketcan test passed inside the VM (no SocketCAN there?)"
((status == 0)) || fail "pytest exited with status $status"
echo "ci_socketcan: OK"
