#!/usr/bin/env bash
# After the test suite: /dev/shm holds nothing of the suite's quadctl runs (iceoryx2 segments
# named quad<16 hex digits>_…). Every run removes its own files when it ends, the next run
# removes a dead run's, and the tests that kill things clean up after themselves: whatever is
# left here is a leak. Exit 1 naming the files.
set -euo pipefail
left=$(find /dev/shm -maxdepth 1 -type f -regextype posix-extended \
    -regex '/dev/shm/quad[0-9a-f]{16}_.*' -printf '%f\n' 2>/dev/null | sort || true)
if [ -n "$left" ]; then
    n=$(printf '%s\n' "$left" | wc -l)
    echo "check-shm-clean: $n file(s) of quadctl runs left in /dev/shm after the tests:" >&2
    printf '%s\n' "$left" | sed 's/_.*//' | sort | uniq -c >&2
    exit 1
fi
echo "check-shm-clean: no file of a quadctl run left in /dev/shm"
