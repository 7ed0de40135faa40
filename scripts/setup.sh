#!/usr/bin/env bash
# Idempotent set-up for Debian 12: system packages, the Python venv that provides
# ONNX Runtime's shared library (and pyarrow/DuckDB for the interoperability tests),
# and the environment the other scripts use. Quick when everything is present.
# Source it (`. scripts/setup.sh`) to get the exported variables.
set -euo pipefail

CROSSWATCH_CACHE="${CROSSWATCH_CACHE:-$HOME/.cache/crosswatch}"
# chromium + chromium-driver: the dashboard's browser test (tests/it/browser.rs).
# GStreamer's RTSP server for Debian's python3 (python3-gi) with the plugins that decode
# vtest.avi and send RTP/JPEG: the live-ingest tests' server (tests/it/live.rs).
APT_PACKAGES=(libopencv-dev clang libclang-dev pkg-config ffmpeg python3-venv openjdk-17-jre-headless chromium chromium-driver
  python3-gi gir1.2-gst-rtsp-server-1.0 gstreamer1.0-plugins-base gstreamer1.0-plugins-good gstreamer1.0-libav)
PY_REQUIREMENTS="onnxruntime==1.32.0 pyarrow==26.0.1 duckdb==2.0.1 pandas==3.1.2 matplotlib==3.11.2 nbclient==0.11.0 nbformat==5.11.1 ipykernel==7.4.0"

missing=()
for pkg in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}" >&2
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

VENV="$CROSSWATCH_CACHE/venv"
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$VENV/.requirements" 2>/dev/null)" != "$PY_REQUIREMENTS" ]; then
  echo "setup: creating $VENV ($PY_REQUIREMENTS)" >&2
  mkdir -p "$CROSSWATCH_CACHE"
  python3 -m venv "$VENV"
  # shellcheck disable=SC2086
  "$VENV/bin/pip" install -q --disable-pip-version-check $PY_REQUIREMENTS
  echo "$PY_REQUIREMENTS" > "$VENV/.requirements"
fi

# The dataset tests' peers: Apache Spark in local mode on Java 17 (tests/it/spark.rs) and
# moto's S3 server (tests/it/s3.rs), kept apart so that changing them does not rebuild the venv.
PY_DATASET_REQUIREMENTS="pyspark==4.0.5 moto[server]==5.1.18"
if [ "$(cat "$VENV/.requirements-dataset" 2>/dev/null)" != "$PY_DATASET_REQUIREMENTS" ]; then
  echo "setup: installing $PY_DATASET_REQUIREMENTS into $VENV" >&2
  # shellcheck disable=SC2086
  "$VENV/bin/pip" install -q --disable-pip-version-check $PY_DATASET_REQUIREMENTS
  echo "$PY_DATASET_REQUIREMENTS" > "$VENV/.requirements-dataset"
fi

ORT_LIB="$(ls "$VENV"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.1* 2>/dev/null | head -n 1)"
if [ -z "$ORT_LIB" ]; then
  echo "setup: ONNX Runtime's shared library is missing from $VENV" >&2
  exit 1
fi

export CROSSWATCH_ORT_LIB="$ORT_LIB"
export CROSSWATCH_PYTHON="$VENV/bin/python"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$CROSSWATCH_CACHE/target}"
export CROSSWATCH_SHARED="${CROSSWATCH_SHARED:-$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/../shared}"
