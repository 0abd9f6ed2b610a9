#!/usr/bin/env python3
"""Peer for the walker's legged EKF: replays the staircase data through gtsam's own legged
estimators (the invariant EKF and the two others of gtsam's LeggedEstimatorExample) and
prints one JSON object with each estimator's final IMU and body position, and its body
position when it initialises (gtsam's estimators wait for the first four-foot contact, so
a comparison takes displacements from that instant).

Usage: gtsam_legged.py DATA_DIR   (DATA_DIR holds staircase_{imu,contacts,metadata}.csv)

gtsam's loader expects imu.csv, contacts.csv and metadata.csv; the files are linked under
those names in a temporary directory so that gtsam reads exactly the data our replay reads.
Exits non-zero (with the reason on stderr) when gtsam is missing: a peer that cannot run
must fail the comparison, never silently pass it.
"""

import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import gtsam
from gtsam.examples import LeggedEstimatorExample as example


def staged_dataset(data_dir: Path, stage: Path) -> Path:
    for name in ("imu", "contacts", "metadata"):
        source = data_dir / f"staircase_{name}.csv"
        if not source.is_file():
            raise FileNotFoundError(f"{source} is missing")
        (stage / f"{name}.csv").symlink_to(source.resolve())
    return stage


def body_position(row: dict, body_P_imu: "gtsam.Pose3") -> list:
    """The example logs the IMU frame; the body frame is what our replay reports."""
    rotation = gtsam.Rot3.RzRyRx(row["roll"], row["pitch"], row["yaw"])
    world_T_imu = gtsam.Pose3(rotation, np.array([row[k] for k in "xyz"]))
    return np.asarray(world_T_imu.compose(body_P_imu.inverse()).translation()).tolist()


def main() -> int:
    if len(sys.argv) != 2:
        print("usage: gtsam_legged.py DATA_DIR", file=sys.stderr)
        return 2
    data_dir = Path(sys.argv[1])
    body_P_imu = example.make_legged_estimator_params().body_P_imu
    with tempfile.TemporaryDirectory() as stage:
        dataset = example.load_legged_csv_dataset(staged_dataset(data_dir, Path(stage)))
        results = example.replay_legged_variants(dataset)
        # The estimators hold their initial state until all four feet touch the ground.
        init_time = example.first_full_contact_time(dataset)
    out = {
        "gtsam_version": getattr(gtsam, "__version__", "unknown"),
        "init_time_s": init_time,
        "estimators": {},
    }
    for name, result in results.items():
        final = result["final"]
        init = next(r for r in result["trajectory"] if r["timestamp_s"] >= init_time)
        out["estimators"][name] = {
            "init_body_position_m": body_position(init, body_P_imu),
            "final_imu_position_m": [final["x"], final["y"], final["z"]],
            "final_body_position_m": body_position(final, body_P_imu),
            "final_rpy_deg": [float(np.degrees(final[k])) for k in ("roll", "pitch", "yaw")],
            "path_length_m": result["path_length"],
        }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
