#!/usr/bin/env bash
# Installs what the benchmarks compare against (not needed to build, run or test):
# OpenCV and numpy for deploy/bench/opencv_cornersubpix.py, from PyPI.
set -euo pipefail
python3 -m pip install --quiet opencv-python-headless numpy
python3 -c "import cv2, numpy; print('OpenCV', cv2.__version__, 'numpy', numpy.__version__)"
