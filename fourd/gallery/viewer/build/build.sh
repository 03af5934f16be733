#!/bin/sh
# Rebuilds fourd/gallery/viewer/three.min.js and LICENSE from the npm registry: three.js core, GLTFLoader and
# OrbitControls (entry.js) bundled by esbuild into one minified classic script (an IIFE, no ES modules: Chromium
# refuses module scripts on file:// pages). Run by hand when the pinned version changes, never in CI; the result is
# committed. The same pins give the same bytes: the script prints the sha256 that README.md records.
#
#   sh fourd/gallery/viewer/build/build.sh        (needs node and npm, and the registry)
set -eu
THREE_VERSION=0.187.0
ESBUILD_VERSION=0.28.2
here=$(cd "$(dirname "$0")" && pwd)
viewer=$(dirname "$here")
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cp "$here/entry.js" "$work/entry.js"
cd "$work"
npm init -y >/dev/null
npm install --no-audit --no-fund --save-exact "three@$THREE_VERSION" "esbuild@$ESBUILD_VERSION" >/dev/null
./node_modules/.bin/esbuild entry.js --bundle --minify --format=iife --target=es2020 --legal-comments=none \
  --banner:js="/* three.js $THREE_VERSION (npm three@$THREE_VERSION, MIT License: LICENSE) core + GLTFLoader + OrbitControls; bundled with esbuild $ESBUILD_VERSION by build/build.sh */" \
  --outfile=three.min.js --log-level=warning
cp three.min.js "$viewer/three.min.js"
cp node_modules/three/LICENSE "$viewer/LICENSE"
echo "three@$THREE_VERSION esbuild@$ESBUILD_VERSION -> $viewer/three.min.js"
wc -c < "$viewer/three.min.js"
sha256sum "$viewer/three.min.js" | cut -d' ' -f1
