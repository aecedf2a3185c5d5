#!/bin/bash
# test_draco_js.sh - meshik's Draco buffers through a JavaScript decoder, and
# a JavaScript encoder's buffers through meshik's shim.
#
# Uses the npm package draco3d (pinned in tests/js/package.json +
# package-lock.json; installed with `npm ci` into tests/js/node_modules when
# missing; SKIP if node or npm is not installed, FAIL if npm ci fails).
#   1. tests/js/mdraco_export.c (built here against build/libmeshikproto.a)
#      writes buffers from meshik's encoder + expected.json;
#   2. tests/js/check_draco3d.mjs decodes them with draco3d (count, order,
#      faces, ids, error bound) and encodes the same grid and handles with
#      draco3d's encoder;
#   3. mdraco_export check decodes those with the shim (point-id attribute
#      found with and without metadata, sequential order, edgebreaker + ids).
ROOT=${MESHIK_ROOT:-$(cd "$(dirname "$0")/../.." && pwd)}
B=${MESHIK_BUILD:-$ROOT/build}
JS=$ROOT/tests/js
NAME=draco_js
T=$(mktemp -d /tmp/meshik_draco_js.XXXXXX)
trap 'rm -rf "$T"' EXIT

if ! command -v node >/dev/null 2>&1; then
	echo "SKIP $NAME: node is not installed"
	exit 0
fi
if [ ! -f "$JS/node_modules/draco3d/package.json" ]; then
	if ! command -v npm >/dev/null 2>&1; then
		echo "SKIP $NAME: npm is not installed and tests/js/node_modules is missing"
		exit 0
	fi
	# npm is there (make deps installs it; CI reaches the npm registry): its failure is the test's
	if ! (cd "$JS" && timeout 180 npm ci --no-audit --no-fund >"$T/npm.log" 2>&1); then
		echo "FAIL $NAME: npm ci failed in tests/js: $(tail -c 300 "$T/npm.log" | tr '\n' ' ')"
		exit 1
	fi
fi
if [ ! -f "$B/libmeshikproto.a" ]; then
	echo "FAIL $NAME: $B/libmeshikproto.a is missing (build with make)"
	exit 1
fi
if ! gcc -std=c11 -O1 -Wall -Wextra -Werror -D_GNU_SOURCE -I"$ROOT/proto" "$JS/mdraco_export.c" \
	"$B/libmeshikproto.a" -ldraco -lstdc++ -lm -o "$T/mdraco_export" 2>"$T/cc.err"; then
	echo "FAIL $NAME: building mdraco_export: $(head -c 500 "$T/cc.err")"
	exit 1
fi
if ! "$T/mdraco_export" export "$T"; then
	echo "FAIL $NAME: mdraco_export export failed"
	exit 1
fi
timeout 120 node "$JS/check_draco3d.mjs" "$T"
rc1=$?
timeout 60 "$T/mdraco_export" check "$T"
rc2=$?
[ $rc1 = 0 ] && [ $rc2 = 0 ]
