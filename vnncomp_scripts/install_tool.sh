#!/usr/bin/env bash
# VNN-COMP install_tool.sh: one argument, "v1". Installs colonverify from this checkout into the
# current Python (COLONVERIFY_PYTHON, default python3) in editable mode, byte-compiles it, then checks that
# it runs.
set -eu

# shellcheck source=vnncomp_scripts/_common.sh
. "$(dirname "$0")/_common.sh"
check_version "${1-}"

echo "Installing $TOOL_NAME from '$TOOL_DIR' into $("$PYTHON" -c 'import sys; print(sys.executable)')"
"$PYTHON" -m pip install -e "$TOOL_DIR"
# byte-compile once: an editable install otherwise compiles its modules in every instance's process
# wherever bytecode is not written back (PYTHONDONTWRITEBYTECODE, a read-only checkout): ~0.08 s each
"$PYTHON" -m compileall -q "$TOOL_DIR/colonverify"
"$PYTHON" -m colonverify --version
