#!/usr/bin/env bash
# Checks of the sources that need no build (run by deploy/test.sh, so by CI): every C++ file formatted by the
# project's .clang-format, and no source file in core/, server/ or client/ over 500 lines (issue 13: a file
# that grows past that does more than one thing).
set -euo pipefail
cd "$(dirname "$0")/.."
status=0
mapfile -t sources < <(git ls-files '*.cpp' '*.h' 2>/dev/null || find . -name '*.cpp' -o -name '*.h' | grep -v '^./build/')
# One clang-format per file, as many at once as cores; each prints its file's name when it is not formatted.
mapfile -t unformatted < <(for f in "${sources[@]}"; do [[ -f "$f" ]] && printf '%s\0' "$f"; done |
  xargs -0 -r -n 8 -P "$(nproc)" sh -c 'for f; do clang-format --dry-run -Werror "$f" >/dev/null 2>&1 || echo "$f"; done' sh)
if ((${#unformatted[@]})); then
  echo "check-sources: not formatted by .clang-format (run: clang-format -i FILE): ${unformatted[*]}" >&2
  status=1
fi
while read -r lines file; do
  if [[ "$file" != total && "$lines" -gt 500 ]]; then
    echo "check-sources: $file has $lines lines (at most 500 in core/, server/, client/): split it by concern" >&2
    status=1
  fi
done < <(for f in "${sources[@]}"; do case "$f" in core/*|server/*|client/*) [[ -f "$f" ]] && wc -l "$f";; esac; done)
if ((status == 0)); then echo "check-sources: ${#sources[@]} files formatted, none over 500 lines"; fi
exit "$status"
