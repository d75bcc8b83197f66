#!/bin/bash
# The golden sessions' `astrocal solve --json` keep every key and number they had before the proto became the
# calibration's one schema (issue 26): tests/data/solve_json/ holds the outputs of the build before it (b398a14),
# compared key for key by compare_solve_json.py (keys may only be added). The comparison is shown to fail first,
# on a copy with one number changed and one key taken out.
#   golden_solve_test.sh ASTROCAL SOURCE_DIR [--keys-only]
# Bit for bit, as on the build that made them; --keys-only (a sanitizer build, whose other optimisation moves
# the batch estimator's iterations: its last step, residuals of 1e-5″ in their sixth digit) compares the keys,
# the lists' lengths and the strings.
set -euo pipefail
astrocal=$1
src=$2
mode=${3:-}
compare="python3 $src/tests/tools/compare_solve_json.py"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

python3 - "$src/tests/data/solve_json/paper.batch.json.gz" "$work/changed.json" <<'PY'
import gzip, json, sys
d = json.load(gzip.open(sys.argv[1], "rt"))
d["beta_deg"][0] += 1e-6
del d["validation"]["residual_rms_arcsec"]
json.dump(d, open(sys.argv[2], "w"))
PY
if $compare "$src/tests/data/solve_json/paper.batch.json.gz" "$work/changed.json" > "$work/changed.out"; then
  echo "compare_solve_json.py found no difference in a changed copy:"; cat "$work/changed.out"; exit 1
fi
grep -q "beta_deg/0" "$work/changed.out" && grep -q "keys gone: \['residual_rms_arcsec'\]" "$work/changed.out" || {
  echo "compare_solve_json.py did not name both changes:"; cat "$work/changed.out"; exit 1; }

status=0
for expected in "$src"/tests/data/solve_json/*.json.gz; do
  name=$(basename "$expected" .json.gz)   # SESSION.ESTIMATOR
  session=${name%.*}
  estimator=${name##*.}
  "$astrocal" solve "$src/tests/data/golden/$session.jsonl.gz" --json --estimator "$estimator" \
    > "$work/$name.json" 2> "$work/$name.err" || true   # single-axis exits 2 with its error document
  if ! $compare "$expected" "$work/$name.json" --rtol 0 $mode; then
    echo "$name: the output differs from tests/data/solve_json/$name.json.gz"; status=1
  fi
done
exit $status
