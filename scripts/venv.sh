#!/usr/bin/env bash
# Create or reuse the virtual environment for a Blender flavour and print its path.
#   scripts/venv.sh latest   -> .venv     bpy 5.x on Python 3.13 (falls back to lts without 3.13)
#   scripts/venv.sh lts      -> .venv-lts bpy 4.5 LTS on Python 3.11
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
flavour=${1:-latest}

works() { "$@" -c 'import sys; assert sys.version_info[:2] >= (3, 11)' >/dev/null 2>&1; }

# A real interpreter path for a Python version: on PATH, or through pyenv.
find_python() {
  local ver=$1 cand prefix
  for cand in "python$ver"; do
    if command -v "$cand" >/dev/null && works "$cand"; then
      "$cand" -c 'import sys; print(sys.executable)'; return 0
    fi
  done
  if command -v pyenv >/dev/null; then
    for v in $(pyenv versions --bare 2>/dev/null | grep -E "^$ver(\.|$)" | sort -rV); do
      prefix=$(pyenv prefix "$v" 2>/dev/null) || continue
      if works "$prefix/bin/python$ver"; then echo "$prefix/bin/python$ver"; return 0; fi
    done
  fi
  return 1
}

venv="$root/.venv"
req="$root/requirements/latest.txt"
if [ "$flavour" = lts ]; then
  venv="$root/.venv-lts"; req="$root/requirements/lts.txt"
  py=$(find_python 3.11) || { echo "venv.sh: Python 3.11 not found" >&2; exit 1; }
elif py=$(find_python 3.13); then
  :
else
  echo "venv.sh: Python 3.13 not found; using bpy 4.5 LTS on Python 3.11 in .venv" >&2
  req="$root/requirements/lts.txt"
  py=$(find_python 3.11) || { echo "venv.sh: Python 3.11 not found either" >&2; exit 1; }
fi

stamp="$venv/.petct-requirements"
if [ ! -x "$venv/bin/python" ] || ! cmp -s "$req" "$stamp"; then
  echo "venv.sh: setting up $venv with $(basename "$req") ($py)" >&2
  rm -rf "$venv"
  "$py" -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req" >&2
  cp "$req" "$stamp"
fi
# The repository root is the package petct_fusion: link it into site-packages.
site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
ln -sfn "$root" "$site/petct_fusion"
echo "$venv"
