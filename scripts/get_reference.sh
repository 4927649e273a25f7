#!/usr/bin/env bash
# Fetch the reference of results/parity/ and results/bench/: NM512/dreamerv3-torch at commit 6ef8646
# (the merge of its PR #81), unmodified, into third_party/dreamerv3-torch (git-ignored). That is where
# scripts/reference/*.py, scripts/parity.py and tests/test_parity.py look for it when DREAMERV3_TORCH
# is not set; with DREAMERV3_TORCH set they look there alone.
#
#   bash scripts/get_reference.sh                  # git clone https://github.com/NM512/dreamerv3-torch
#   bash scripts/get_reference.sh --from DIR       # copy a local copy instead (no network)
#   bash scripts/get_reference.sh [...] --to DEST  # put it at DEST, not third_party/dreamerv3-torch
#
# A --from copy that is a git checkout is cloned and checked out at 6ef8646; one without .git is
# copied as it is (its files are taken to be that commit's: nothing here can check them). A DEST
# that already holds a dreamer.py is left as it is; any other existing DEST is an error.
set -euo pipefail
COMMIT=6ef8646
URL=https://github.com/NM512/dreamerv3-torch
REPO=$(cd "$(dirname "$0")/.." && pwd)
DEST=$REPO/third_party/dreamerv3-torch
FROM=""
usage() { echo "usage: $0 [--from DIR] [--to DEST]" >&2; exit 2; }
while [ $# -gt 0 ]; do
  case "$1" in
    --from) [ $# -ge 2 ] || usage; FROM=$2; shift 2 ;;
    --to) [ $# -ge 2 ] || usage; DEST=$2; shift 2 ;;
    -h|--help) sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) usage ;;
  esac
done

if [ -e "$DEST" ]; then
  if [ -f "$DEST/dreamer.py" ]; then
    echo "dreamerv3-torch is already at $DEST: left as it is"
    exit 0
  fi
  echo "error: $DEST exists and holds no dreamer.py: remove it or name another --to" >&2
  exit 1
fi
if [ -n "$FROM" ] && [ ! -f "$FROM/dreamer.py" ]; then
  echo "error: no dreamer.py in $FROM: not a copy of NM512/dreamerv3-torch" >&2
  exit 1
fi

mkdir -p "$(dirname "$DEST")"
DEST=$(cd "$(dirname "$DEST")" && pwd)/$(basename "$DEST")
work=$(mktemp -d "$(dirname "$DEST")/.get_reference.XXXXXX")   # same filesystem: the last step is a rename
trap 'rm -rf "$work"' EXIT
if [ -z "$FROM" ]; then
  git clone --quiet "$URL" "$work/ref"
  git -C "$work/ref" checkout --quiet "$COMMIT"
elif [ -e "$FROM/.git" ]; then
  git clone --quiet "$FROM" "$work/ref"
  git -C "$work/ref" checkout --quiet "$COMMIT"
else
  cp -R "$FROM/." "$work/ref"
  chmod -R u+w "$work/ref"   # a read-only source gives read-only copies, which rm could not remove
fi
mv "$work/ref" "$DEST"
echo "dreamerv3-torch ($COMMIT) is at $DEST"
if [ "$DEST" != "$REPO/third_party/dreamerv3-torch" ]; then
  echo "use it with: export DREAMERV3_TORCH=$DEST"
fi
