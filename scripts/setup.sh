#!/usr/bin/env bash
# Set up panok_cv in ./.venv from a Python >= 3.12 found on this machine, with the pinned versions of
# constraints.txt. Idempotent: a second run with unchanged pins only re-checks the environment.
#
# mrcal is installed with --no-deps: its wheel declares pyfltk (needs an FLTK build) and
# opencv-python-headless (would replace the contrib cv2 that panok_cv needs). Its real runtime needs
# (numpysane, gnuplotlib, shapely, pyyaml) come from the [mrcal] extra.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=.venv

find_python() {
    local candidates=()
    [ -n "${PANOK_PYTHON:-}" ] && candidates+=("$PANOK_PYTHON")
    candidates+=(python3.14 python3.13 python3.12)
    if command -v pyenv >/dev/null 2>&1; then
        local root; root=$(pyenv root)
        for d in "$root"/versions/3.1[2-9]*; do [ -x "$d/bin/python" ] && candidates+=("$d/bin/python"); done
    fi
    for d in /usr/local/bin /usr/bin /opt/homebrew/bin "$HOME/.local/bin"; do
        for v in 3.14 3.13 3.12; do candidates+=("$d/python$v"); done
    done
    candidates+=(python3 python)
    for c in "${candidates[@]}"; do
        local exe; exe=$(command -v "$c" 2>/dev/null) || continue
        if "$exe" -c 'import sys, venv; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null; then
            echo "$exe"; return 0
        fi
    done
    return 1
}

stamp="$venv/.panok-setup-stamp"
want=$(cat constraints.txt pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)
if [ -x "$venv/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    echo "panok setup: $venv is up to date"
    exit 0
fi

if ! py=$(find_python); then
    echo "panok setup: no Python >= 3.12 found (tried PANOK_PYTHON, python3.12+, pyenv versions, python3)." >&2
    echo "Install Python 3.12 or newer (e.g. 'pyenv install 3.12') or set PANOK_PYTHON=/path/to/python3.12." >&2
    exit 1
fi
echo "panok setup: using $py ($("$py" --version 2>&1))"
[ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
pip=("$venv/bin/python" -m pip --disable-pip-version-check -q)
"${pip[@]}" install --upgrade pip setuptools wheel
"${pip[@]}" install -c constraints.txt -e ".[test,mrcal]"
mrcal_pin=$(grep -E '^mrcal==' constraints.txt)
"${pip[@]}" install --no-deps "$mrcal_pin"
# opencv-python-headless must never shadow the contrib build
if "$venv/bin/python" -m pip show opencv-python-headless >/dev/null 2>&1; then
    "${pip[@]}" uninstall -y opencv-python-headless
    "${pip[@]}" install --force-reinstall --no-deps -c constraints.txt opencv-contrib-python-headless
fi
"$venv/bin/python" - <<'PY'
import cv2, mrcal, pycolmap, sklearn, panok_cv
assert hasattr(cv2, "omnidir"), "cv2 is not the contrib build (cv2.omnidir missing)"
print(f"panok setup: ok (panok_cv {panok_cv.__version__}, OpenCV {cv2.__version__} contrib, "
      f"pycolmap {pycolmap.__version__}, mrcal, scikit-learn {sklearn.__version__})")
PY
echo "$want" > "$stamp"
