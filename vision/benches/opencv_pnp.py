#!/usr/bin/env python3
"""Same-run reference for the vision localization bench: times OpenCV's
cv2.solvePnPRansac (P3P minimal solver, one thread) on the correspondences the Rust bench
wrote, and reports the median time per call and the position error against the truth.

Usage: opencv_pnp.py PROBLEMS.json  -> prints one JSON object on stdout.
Exit status 3 when cv2/numpy are missing (the bench then skips the comparison).
"""
import json
import statistics
import sys
import time

try:
    import cv2
    import numpy as np
except ImportError as e:  # the bench reports and skips
    print(json.dumps({"error": f"missing python module: {e}"}))
    sys.exit(3)


def main(path):
    with open(path) as f:
        spec = json.load(f)
    cam = spec["camera"]
    k = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]], dtype=np.float64)
    dist = np.array([cam["k1"], cam["k2"], cam["p1"], cam["p2"]], dtype=np.float64)
    cv2.setNumThreads(1)
    flag = getattr(cv2, spec.get("method", "SOLVEPNP_P3P"))
    repeats = int(spec.get("repeats", 20))
    times_us, errors_m, failures = [], [], 0
    for prob in spec["problems"]:
        obj = np.array(prob["object"], dtype=np.float64).reshape(-1, 1, 3)
        img = np.array(prob["image"], dtype=np.float64).reshape(-1, 1, 2)
        best = float("inf")
        result = None
        for _ in range(repeats):
            t0 = time.perf_counter()
            result = cv2.solvePnPRansac(
                obj, img, k, dist,
                iterationsCount=int(spec["max_iterations"]),
                reprojectionError=float(spec["threshold_px"]),
                confidence=float(spec["confidence"]),
                flags=flag,
            )
            best = min(best, time.perf_counter() - t0)
        times_us.append(best * 1e6)
        ok, rvec, tvec = result[0], result[1], result[2]
        if not ok:
            failures += 1
            continue
        rot, _ = cv2.Rodrigues(rvec)
        centre = (-rot.T @ tvec).ravel()
        errors_m.append(float(np.linalg.norm(centre - np.array(prob["true_position"]))))
    print(json.dumps({
        "opencv_version": cv2.__version__,
        "method": spec.get("method", "SOLVEPNP_P3P"),
        "problems": len(spec["problems"]),
        "median_us": statistics.median(times_us) if times_us else None,
        "failures": failures,
        "median_position_error_m": statistics.median(errors_m) if errors_m else None,
    }))


if __name__ == "__main__":
    main(sys.argv[1])
