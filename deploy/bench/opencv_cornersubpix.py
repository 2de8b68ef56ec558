#!/usr/bin/env python3
"""OpenCV's cornerSubPix on the checker frames the vision benchmark wrote.

Reads DIR/truth.json ([{"file", "x_px", "y_px"}, ...]), starts cornerSubPix at the
true corner rounded to the nearest pixel plus up to one pixel of offset (a
detection's accuracy), and prints JSON: radial RMS error (px) and the median time
per corner (us). Needs `pip install opencv-python-headless numpy`.
"""
import json
import sys
import time

import cv2
import numpy as np

def main(d):
    truth = json.load(open(f"{d}/truth.json"))
    errs, times = [], []
    rng = np.random.default_rng(7)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    for t in truth:
        img = cv2.imread(f"{d}/{t['file']}", cv2.IMREAD_GRAYSCALE)
        start = np.array([[[round(t["x_px"]) + rng.integers(-1, 2), round(t["y_px"]) + rng.integers(-1, 2)]]], np.float32)
        t0 = time.perf_counter()
        c = cv2.cornerSubPix(img, start, (11, 11), (-1, -1), crit)
        times.append((time.perf_counter() - t0) * 1e6)
        errs.append(np.hypot(c[0, 0, 0] - t["x_px"], c[0, 0, 1] - t["y_px"]))
    errs = np.array(errs)
    print(json.dumps({
        "frames": len(errs),
        "radial_rms_px": float(np.sqrt(np.mean(errs ** 2))),
        "median_us": float(np.median(times)),
        "opencv": cv2.__version__,
    }))

if __name__ == "__main__":
    main(sys.argv[1])
