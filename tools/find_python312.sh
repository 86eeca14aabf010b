#!/usr/bin/env bash
# Print the path of a working CPython 3.12 interpreter, or fail with a clear message.
# Order: python3.12 on PATH (if it really runs), then any pyenv-installed 3.12.x.
set -u
if command -v python3.12 >/dev/null 2>&1 && python3.12 -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then
  command -v python3.12
  exit 0
fi
roots=()
if command -v pyenv >/dev/null 2>&1; then roots+=("$(pyenv root)"); fi
roots+=("${PYENV_ROOT:-$HOME/.pyenv}")
for root in "${roots[@]}"; do
  for candidate in $(ls -d "$root"/versions/3.12*/bin/python3.12 2>/dev/null | sort -V -r); do
    if "$candidate" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then
      echo "$candidate"
      exit 0
    fi
  done
done
echo "error: CPython 3.12 not found (the ROS 2 Jazzy wheels need it). Install it, e.g. 'pyenv install 3.12', or put python3.12 on PATH." >&2
exit 1
