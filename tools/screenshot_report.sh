#!/usr/bin/env bash
# Open a satphase report in a real headless browser (Debian's chromium) and screenshot it,
# with the network cut off (every host name resolves to nothing), so the page can only
# show what it holds itself.
#   tools/screenshot_report.sh REPORT.html SHOT.png [WIDTH,HEIGHT]     (default 1200,4000)
# Needs chromium (apt-get install -y chromium). Runs as root too (--no-sandbox).
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: $0 REPORT.html SHOT.png [WIDTH,HEIGHT]" >&2
  exit 2
fi
report="$(realpath "$1")"
shot="$(realpath -m "$2")"
size="${3:-1200,4000}"
browser="$(command -v chromium || command -v chromium-browser || true)"
if [ -z "$browser" ]; then
  echo "error: chromium not found (apt-get install -y chromium)" >&2
  exit 1
fi
profile="$(mktemp -d)"
trap 'rm -rf "$profile"' EXIT
"$browser" --headless --no-sandbox --disable-gpu --hide-scrollbars \
  --user-data-dir="$profile" --no-first-run --disable-extensions \
  --host-resolver-rules='MAP * ~NOTFOUND' --no-proxy-server \
  --window-size="$size" --screenshot="$shot" "file://$report" 2>"$profile/chromium.log" || {
  echo "error: chromium failed; its log:" >&2
  tail -5 "$profile/chromium.log" >&2
  exit 1
}
test -s "$shot"
echo "$shot: screenshot of $report at $size"
