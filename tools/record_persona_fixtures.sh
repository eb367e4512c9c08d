#!/usr/bin/env bash
# Record tests/fixtures/{px4,ardupilot}_sitl_probe.json from the real SITL builds: the probe of
# tests/test_persona_calibration.py flown on real PX4 SIH and ArduCopter SITL (and, at the same time, on
# the personas, which it compares with them). Run it after a SITL upgrade or a change of the probe, and
# review the fixtures' diff before committing it: the personas are then held to the new recording.
#
#   tools/record_persona_fixtures.sh [px4|ardupilot]...        (default: both; ~2 min each)
#
# The SITL is found as the tests find it (tests/sitl.py): TVGF_PX4_SITL / TVGF_ARDUPILOT_SITL, by default
# the shared launcher scripts next to this checkout (../shared/px4-sitl/px4-sitl,
# ../shared/ardupilot-sitl/ardupilot-sitl). The SITL's fixed ports are shared with other users of this
# machine through tests/sitl.py's lock file; the instances are always stopped.
set -eu
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SHARED="$(cd "$HERE/.." && pwd)/shared"
export TVGF_PX4_SITL="${TVGF_PX4_SITL:-$SHARED/px4-sitl/px4-sitl}"
export TVGF_ARDUPILOT_SITL="${TVGF_ARDUPILOT_SITL:-$SHARED/ardupilot-sitl/ardupilot-sitl}"
export TVGF_RECORD_PERSONA_FIXTURES=1
export PYTHONPATH="$HERE${PYTHONPATH:+:$PYTHONPATH}"
which=("$@"); [ ${#which[@]} -gt 0 ] || which=(px4 ardupilot)
for ap in "${which[@]}"; do
  case "$ap" in px4|ardupilot) ;; *) echo "record_persona_fixtures.sh: px4 or ardupilot, not $ap" >&2; exit 2;; esac
  # the live test runs the real SITL (and records it) even where the persona then disagrees: || true
  (cd "$HERE" && python3 -m pytest -q -p no:cacheprovider -m sitl -s \
      "tests/test_persona_calibration.py::test_${ap}_persona_matches_live_$( [ "$ap" = px4 ] && echo px4 || echo arducopter)_sitl") || true
  test -s "$HERE/tests/fixtures/${ap}_sitl_probe.json" || { echo "no fixture for $ap recorded" >&2; exit 1; }
done
git -C "$HERE" diff --stat -- tests/fixtures/ || true
