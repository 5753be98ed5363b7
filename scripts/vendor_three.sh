#!/usr/bin/env bash
# Vendor three.js for the viewer (legibml/viewer/static/vendor/) from the npm registry.
#
# Takes only the built module (three.module.js and the three.core.js it
# imports), the WebXR ARButton and the licence, and records the version in
# VERSION. The page loads nothing else at run time.
#
# Usage: scripts/vendor_three.sh [VERSION]    (default: the version in VERSION)
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
vendor="$root/legibml/viewer/static/vendor"
version="${1:-$(cat "$vendor/VERSION")}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
(cd "$work" && npm pack --silent "three@$version" >/dev/null && tar xzf "three-$version.tgz")
pkg="$work/package"
cp "$pkg/build/three.module.js" "$pkg/build/three.core.js" "$pkg/examples/jsm/webxr/ARButton.js" "$vendor/"
cp "$pkg/LICENSE" "$vendor/LICENSE"
echo "$version" > "$vendor/VERSION"
echo "vendored three@$version into $vendor"
