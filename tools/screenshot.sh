#!/usr/bin/env bash
# Renders an HTML report as a person would see it, with Debian's headless Chromium
# (installed here if missing), to check the report by eye: every image loads, no text is
# cut, every glyph renders.
#   tools/screenshot.sh demo/report/report.html [out.png] [width] [height]
set -euo pipefail
html=$(realpath "$1")
out=${2:-${html%.html}.png}
width=${3:-1280}
height=${4:-6000}
if ! command -v chromium >/dev/null 2>&1; then
  apt-get update -qq && apt-get install -y -qq chromium >/dev/null
fi
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
# The background-networking flags keep Chromium from reaching for the network, which
# this machine does not have; file:// pages need none.
chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
  --disable-background-networking --disable-component-update --disable-sync \
  --hide-scrollbars --user-data-dir="$profile" --window-size="$width,$height" \
  --screenshot="$(realpath -m "$out")" "file://$html" 2>/dev/null
echo "$out"
